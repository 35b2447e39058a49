"""Optional compiled kernels (numba) for the hot path of the paper's plant.

The numpy code in :mod:`fpirhc.method.horizon` and :mod:`fpirhc.method.plant` is the reference implementation and
the fallback; the kernels here are a loop-level transcription of the same formulas for the case the
paper runs thousands of times: a chain of van der Pol oscillators (order 2, any D) with the
log-tamed costs. ``tests/test_kernels.py`` checks them against the numpy reference to round-off.

Used only when numba imports and ``FPIRHC_NUMBA`` is not ``0``; ``make_grad_kernel`` returns None
otherwise (or for any other plant), and callers fall back to numpy. Compiled functions are cached
on disk (``cache=True``) so that only the first process pays the compile time.
"""
from __future__ import annotations

import functools
import math
import os

import numpy as np

__all__ = ["HAVE_NUMBA", "enabled", "make_grad_kernel", "make_response_kernel", "make_solver_kernel",
           "make_shooting_kernel", "make_feasible_kernel", "make_free_motion_kernel", "make_tracking_kernel",
           "HorizonKernels"]

try:  # pragma: no cover - exercised by whichever environment runs the tests
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    HAVE_NUMBA = False


def enabled() -> bool:
    """Kernels are used: numba is importable and FPIRHC_NUMBA is not '0'."""
    return HAVE_NUMBA and os.environ.get("FPIRHC_NUMBA", "1") != "0"


if HAVE_NUMBA:
    _jit = numba.njit(cache=True, fastmath=False, nogil=True)

    @_jit
    def _pow(u, p):
        """u ** p for u >= 0; by repeated squaring when p is a small whole number (the paper's alphas are)."""
        if p == math.floor(p) and 0.0 <= p <= 64.0:
            n = int(p)
            out = 1.0
            base = u
            while n > 0:
                if n & 1:
                    out *= base
                base *= base
                n >>= 1
            return out
        return u ** p

    @_jit
    def _cost_d(e, A, alpha, M, w, tamed):
        """Derivative of w log(1 + M |e/A|^alpha) (or w |e/A|^alpha): PowerCost.derivative."""
        u = abs(e) / A
        um1 = _pow(u, alpha - 1.0)
        d = alpha * um1 * np.sign(e) / A
        if tamed:
            d = d * M / (1.0 + M * um1 * u)
        return w * d

    @_jit
    def _force_grad(F, lam, m, cost, tamed):
        """The F entry of grad Psi for one DoF and point: P'(F) - lambda / m (dr/dF = 1/m)."""
        return _cost_d(F, cost[4], cost[5], cost[7], cost[6], tamed) - lam / m

    @_jit
    def _vdp_eval(q, v, F, m, k, L0, b, a2, sigma, k12, L12, r, dq, dv):
        """VanDerPolChain.response and .partials at one point: r (D,), dq (D, D) = dr/dq, dv (D,) = diag dr/dq'."""
        D = q.shape[0]
        for j in range(D):
            y = q[j] - L0[j]
            r[j] = -k[j] * y - b[j] * (y * y - a2[j]) * v[j] + F[j]
            for l in range(D):
                dq[j, l] = 0.0
            dq[j, j] = -k[j] - 2.0 * b[j] * y * v[j]
            dv[j] = -b[j] * (y * y - a2[j]) / m[j]
        if k12 != 0.0:
            for l in range(D - 1):
                d = q[l + 1] - q[l] - L12
                ad = abs(d)
                adm1 = _pow(ad, sigma - 1.0)
                g = adm1 * ad * np.sign(d)
                kd = k12 * sigma * adm1
                r[l] += k12 * g
                r[l + 1] -= k12 * g
                dq[l, l] -= kd
                dq[l, l + 1] += kd
                dq[l + 1, l] += kd
                dq[l + 1, l + 1] -= kd
        for j in range(D):
            r[j] /= m[j]
            for l in range(D):
                dq[j, l] /= m[j]

    @_jit
    def _vdp_response(z, F, m, k, L0, b, a2, sigma, k12, L12, out):
        D = z.shape[1]
        dq = np.empty((D, D))
        dv = np.empty(D)
        _vdp_eval(z[0], z[1], F, m, k, L0, b, a2, sigma, k12, L12, out, dq, dv)

    @_jit
    def _workspace(N, D):
        return (np.empty((N, D)), np.empty((N, D)), np.empty(D), np.empty(D), np.empty(D), np.empty(D),
                np.empty((D, D)), np.empty(D))

    @_jit
    def _grad_row(x, g, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        """HorizonProblem.grad for one x of an order-2 VanDerPolChain, into g, using workspace ws."""
        P, gP, qi, vi, Fi, r, dq, dv = ws
        N, D = qN.shape
        K = N - 2
        DK = D * K
        idt, idt2 = 1.0 / dt, 1.0 / (dt * dt)
        A_c, al_c, A_t, al_t, A_f, al_f, B_u, M = (cost[0], cost[1], cost[2], cost[3], cost[4], cost[5],
                                                    cost[6], cost[7])
        for j in range(D):
            P[0, j] = fixed[0, j]
            P[1, j] = fixed[1, j]
            for p in range(K):
                P[2 + p, j] = x[j * K + p]
        gP[:, :] = 0.0
        for i in range(K):
            for j in range(D):
                qi[j] = P[i, j]
                vi[j] = (P[i + 1, j] - P[i, j]) * idt
                Fi[j] = x[DK + j * K + i]
            _vdp_eval(qi, vi, Fi, m, k, L0, b, a2, sigma, k12, L12, r, dq, dv)
            for j in range(D):
                acc = (P[i + 2, j] - 2.0 * P[i + 1, j] + P[i, j]) * idt2
                lam_j = x[2 * DK + j * K + i]
                g[2 * DK + j * K + i] = acc - r[j]  # c_j(i)
                g[DK + j * K + i] = _force_grad(Fi[j], lam_j, m[j], cost, tamed)
            for kk in range(D):
                lam_k = x[2 * DK + kk * K + i]
                Lq = 0.0
                for j in range(D):
                    Lq += x[2 * DK + j * K + i] * dq[j, kk]
                Lv = lam_k * dv[kk]
                gP[i, kk] += lam_k * idt2 - Lq + Lv * idt
                gP[i + 1, kk] += -2.0 * lam_k * idt2 - Lv * idt
                gP[i + 2, kk] += lam_k * idt2
        for j in range(D):
            for p in range(K):
                e = qN[2 + p, j] - P[2 + p, j]
                if p < K - 1:
                    cd = _cost_d(e, A_c, al_c, M, 1.0, tamed)
                else:
                    cd = _cost_d(e, A_t, al_t, M, 1.0, tamed)
                g[j * K + p] = gP[2 + p, j] - cd

    @_jit
    def _grad_vdp(X, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed, G):
        """HorizonProblem.grad for an order-2 VanDerPolChain, rows of X (B, nx) into G (B, nx)."""
        ws = _workspace(qN.shape[0], qN.shape[1])
        for bidx in range(X.shape[0]):
            _grad_row(X[bidx], G[bidx], ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)


if HAVE_NUMBA:

    @_jit
    def _grad1(x, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        g = np.empty(x.size)
        _grad_row(x, g, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
        return g

    @_jit
    def _norm(v):
        return math.sqrt(np.dot(v, v))

    @_jit
    def _jacobian(x, g0, dx, colour, pattern, ncol, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        """jacobian.forward_difference (full when ncol == nx and colour is the identity, else coloured)."""
        nx = x.size
        h = (x + dx) - x
        J = np.zeros((nx, nx))
        xp = np.empty(nx)
        for c in range(ncol):
            xp[:] = x
            for mm in range(nx):
                if colour[mm] == c:
                    xp[mm] = x[mm] + h[mm]
            gp = _grad1(xp, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            for mm in range(nx):
                if colour[mm] == c:
                    for r in range(nx):
                        if pattern[r, mm]:
                            J[r, mm] = (gp[r] - g0[r]) / h[mm]
        return J

    @_jit
    def _solve_vdp(x0, rule, iterations, jac_every, dx, A, Dd, x_star, sign, eps, lm_mu, colour, pattern, ncol,
                   fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        """HorizonOptimizer._solve for the three rules (0 transpose, 1 newton, 2 lm), fused."""
        nx = x0.size
        ws = _workspace(qN.shape[0], qN.shape[1])
        x = x0.copy()
        g = _grad1(x, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
        gnorm0 = _norm(g)
        gnorm = gnorm0
        evals = 1
        J = np.zeros((nx, nx))
        JtJ = np.zeros((nx, nx))
        r_def = np.zeros(nx)
        mu = -1.0
        status = 0
        done = 0
        have_J = False
        rcond = 2.220446049250313e-16 * nx  # numpy's rcond=None
        for it in range(iterations):
            if it % jac_every == 0:
                J = _jacobian(x, g, dx, colour, pattern, ncol, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12,
                              cost, tamed)
                have_J = True
                evals += ncol
                if rule == 2:
                    JtJ = J.T @ J
                    if mu < 0.0:
                        mu = lm_mu * max(np.max(np.diag(JtJ)), 1.0)
            if rule == 0:
                h = J.T @ g
                nh = _norm(h)
                x_new = x + sign * ((math.atanh(math.tanh(x_star + A * nh + Dd) / 2.0) - x_star) / (nh + eps)) * h
            elif rule == 1:
                ng = _norm(g)
                r_def = r_def + sign * ((math.atanh(math.tanh(x_star + A * ng + Dd) / 2.0) - x_star) / (ng + eps)) * g
                x_new = x + np.linalg.lstsq(J, r_def - g, rcond)[0]
            else:
                M = JtJ.copy()
                for i in range(nx):
                    M[i, i] += mu
                x_new = x - np.linalg.solve(M, J.T @ g)
            g_new = _grad1(x_new, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            evals += 1
            done = it + 1
            gnorm_new = _norm(g_new)
            if not np.isfinite(gnorm_new):
                status = 1
                break
            if rule == 2:
                if gnorm_new < gnorm:
                    mu /= 3.0
                else:
                    mu *= 4.0
                    continue
            x = x_new
            g = g_new
            gnorm = gnorm_new
        return x, g, gnorm0, gnorm, done, status, J, have_J, evals


if HAVE_NUMBA:

    @_jit
    def _cost_v(e, A, alpha, M, w, tamed):
        """PowerCost.value: w log(1 + M |e/A|^alpha) (or w |e/A|^alpha)."""
        p = (abs(e) / A) ** alpha
        if tamed:
            return w * math.log1p(M * p)
        return w * p

    @_jit
    def _rollout_vdp(F, P, DQ, DV, start, ws, fixed, dt, m, k, L0, b, a2, sigma, k12, L12):
        """HorizonProblem.rollout: the N points P (N, D) for forces F (D K, j-major) of an order-2 chain.

        Also stores the model's partials at every constraint, DQ (K, D, D) = dr/dq and DV (K, D) = dr/dq'
        (the adjoint needs them at the same states). ``start`` > 0 keeps P[:start + 2], DQ[:start], DV[:start]
        as they are (the points before constraint ``start`` do not depend on F[.., start:]).
        """
        _, _, qi, vi, Fi, r, dq, dv = ws
        N, D = P.shape
        K = N - 2
        idt, dt2 = 1.0 / dt, dt * dt
        if start == 0:
            for j in range(D):
                P[0, j] = fixed[0, j]
                P[1, j] = fixed[1, j]
        for i in range(start, K):
            for j in range(D):
                qi[j] = P[i, j]
                vi[j] = (P[i + 1, j] - P[i, j]) * idt
                Fi[j] = F[j * K + i]
            _vdp_eval(qi, vi, Fi, m, k, L0, b, a2, sigma, k12, L12, r, dq, dv)
            DQ[i, :, :] = dq
            DV[i, :] = dv
            for j in range(D):
                P[i + 2, j] = 2.0 * P[i + 1, j] - P[i, j] + dt2 * r[j]

    @_jit
    def _multipliers_vdp(P, lam, DQ, DV, Lq, Lv, qN, dt, cost, tamed):
        """HorizonProblem.multipliers at the points P (N, D) with the partials DQ, DV of the rollout:
        lambda (D K, j-major) into lam (the chain's dr/dz does not depend on F)."""
        N, D = P.shape
        K = N - 2
        idt, idt2, dt2 = 1.0 / dt, 1.0 / (dt * dt), dt * dt
        for i in range(K - 1, -1, -1):
            for kk in range(D):
                e = qN[i + 2, kk] - P[i + 2, kk]
                if i < K - 1:
                    acc = _cost_d(e, cost[0], cost[1], cost[7], 1.0, tamed)
                else:
                    acc = _cost_d(e, cost[2], cost[3], cost[7], 1.0, tamed)
                if i + 1 < K:  # constraint i+1 touches point i+2 with stencil offset 1
                    acc -= -2.0 * lam[kk * K + i + 1] * idt2 - Lv[i + 1, kk] * idt
                if i + 2 < K:  # constraint i+2, offset 0
                    acc -= lam[kk * K + i + 2] * idt2 - Lq[i + 2, kk] + Lv[i + 2, kk] * idt
                lam[kk * K + i] = acc * dt2
            for kk in range(D):
                s = 0.0
                for j in range(D):
                    s += lam[j * K + i] * DQ[i, j, kk]
                Lq[i, kk] = s
                Lv[i, kk] = lam[kk * K + i] * DV[i, kk]

    @_jit
    def _shooting_workspace(N, D):
        """(P, DQ, DV, Lq, Lv, g): rollout points and partials, adjoint sums, a gradient row."""
        K = N - 2
        return (np.empty((N, D)), np.empty((K, D, D)), np.empty((K, D)), np.zeros((K, D)), np.zeros((K, D)),
                np.empty(3 * D * K))

    @_jit
    def _pack_qF(P, F, x):
        """The q and F blocks of x from the points P (N, D) and the forces F (D K, j-major)."""
        N, D = P.shape
        K = N - 2
        for j in range(D):
            for i in range(K):
                x[j * K + i] = P[i + 2, j]
        x[D * K:2 * D * K] = F

    @_jit
    def _feasible_vdp(F, x, polish, start, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        """HorizonProblem.feasible_point for an order-2 chain, into x (F is not modified); ``start`` as in
        _rollout_vdp (the workspace sw must then hold the rollout of an F equal to this one before it)."""
        P, DQ, DV, Lq, Lv, g = sw
        N, D = P.shape
        K = N - 2
        DK = D * K
        _rollout_vdp(F, P, DQ, DV, start, ws, fixed, dt, m, k, L0, b, a2, sigma, k12, L12)
        _pack_qF(P, F, x)
        lam = x[2 * DK:]
        _multipliers_vdp(P, lam, DQ, DV, Lq, Lv, qN, dt, cost, tamed)
        if polish:  # one Newton step on c = 0 in F: dr/dF = diag(1/m), so F += m c (lambda does not change)
            _grad_row(x, g, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            for j in range(D):
                for i in range(K):
                    x[DK + j * K + i] += m[j] * g[2 * DK + j * K + i]

    @_jit
    def _cost_row(x, qN, cost, tamed):
        """HorizonProblem.cost (C + T + P) of one x of an order-2 chain."""
        N, D = qN.shape
        K = N - 2
        DK = D * K
        total = 0.0
        for j in range(D):
            for i in range(K):
                e = qN[i + 2, j] - x[j * K + i]
                if i < K - 1:
                    total += _cost_v(e, cost[0], cost[1], cost[7], 1.0, tamed)
                else:
                    total += _cost_v(e, cost[2], cost[3], cost[7], 1.0, tamed)
                total += _cost_v(x[DK + j * K + i], cost[4], cost[5], cost[7], cost[6], tamed)
        return total

    @_jit
    def _reduced_cost_vdp(F, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        """HorizonProblem.reduced_cost: C + T + P at (rollout(F), F) (sw[5] holds that x, lambda = 0)."""
        P, DQ, DV, x = sw[0], sw[1], sw[2], sw[5]
        _rollout_vdp(F, P, DQ, DV, 0, ws, fixed, dt, m, k, L0, b, a2, sigma, k12, L12)
        _pack_qF(P, F, x)
        return _cost_row(x, qN, cost, tamed)

    @_jit
    def _points_vdp(F, fixed, dt, m, k, L0, b, a2, sigma, k12, L12):
        """HorizonProblem.estimate: the N points (N, D) of the rollout under F (D K, j-major)."""
        N, D = fixed.shape[0] + F.size // fixed.shape[1], fixed.shape[1]
        K = N - 2
        ws = _workspace(N, D)
        P = np.empty((N, D))
        _rollout_vdp(F, P, np.empty((K, D, D)), np.empty((K, D)), 0, ws, fixed, dt, m, k, L0, b, a2, sigma, k12,
                     L12)
        return P

    @_jit
    def _free_motion_vdp(z0, steps, dt, m, k, L0, b, a2, sigma, k12, L12, Z, R):
        """plant.free_motion for a chain: explicit Euler with F = 0, states into Z (steps+1, 2, D), responses R."""
        D = z0.shape[1]
        F0 = np.zeros(D)
        dq = np.empty((D, D))
        dv = np.empty(D)
        r = np.empty(D)
        Z[0, :, :] = z0
        for s in range(steps + 1):
            _vdp_eval(Z[s, 0], Z[s, 1], F0, m, k, L0, b, a2, sigma, k12, L12, r, dq, dv)
            R[s, :] = r
            if s < steps:
                for j in range(D):
                    Z[s + 1, 0, j] = Z[s, 0, j] + dt * Z[s, 1, j]
                    Z[s + 1, 1, j] = Z[s, 1, j] + dt * r[j]

    @_jit
    def _cholesky(A, L):
        """Lower Cholesky factor of A into L; False if A is not (numerically) positive definite."""
        n = A.shape[0]
        L[:, :] = 0.0
        for j in range(n):
            s = A[j, j]
            for kk in range(j):
                s -= L[j, kk] * L[j, kk]
            if not s > 0.0:
                return False
            L[j, j] = math.sqrt(s)
            for i in range(j + 1, n):
                t = A[i, j]
                for kk in range(j):
                    t -= L[i, kk] * L[j, kk]
                L[i, j] = t / L[j, j]
        return True

    @_jit
    def _cho_solve(L, rhs, out):
        n = L.shape[0]
        for i in range(n):
            s = rhs[i]
            for kk in range(i):
                s -= L[i, kk] * out[kk]
            out[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = out[i]
            for kk in range(i + 1, n):
                s -= L[kk, i] * out[kk]
            out[i] = s / L[i, i]

    @_jit
    def _shoot_vdp(F0, iterations, tol, hstep, shift0, c1, backtrack, min_step, flat_slope,
                   fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed):
        """HorizonOptimizer._solve_shooting for an order-2 chain: status 0 done, 1 non-finite,
        2 iteration limit, 3 line search failed."""
        N, D = qN.shape
        K = N - 2
        DK = D * K
        nx = 3 * DK
        ws = _workspace(N, D)
        sw = _shooting_workspace(N, D)
        Pb, DQb, DVb = np.empty((N, D)), np.empty((K, D, D)), np.empty((K, D))
        F = F0.copy()
        x = np.empty(nx)
        xu = np.empty(nx)
        g = np.empty(nx)
        g0 = np.empty(DK)
        H = np.empty((DK, DK))
        Hs = np.empty((DK, DK))
        L = np.empty((DK, DK))
        d = np.empty(DK)
        Fp = np.empty(DK)
        evals = 0
        done = 0
        gn = 0.0
        status = 2
        while True:
            _feasible_vdp(F, x, True, 0, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            F[:] = x[DK:2 * DK]
            _grad_row(x, g, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            evals += 2
            gn = _norm(g)
            if not np.isfinite(gn):
                status = 1
                break
            if gn <= tol:
                status = 0
                break
            if done == iterations:
                status = 2
                break
            # forward-difference Hessian of the reduced gradient (F block of grad Psi at unpolished points);
            # a column perturbs F(j, i): the rollout restarts at constraint i from the base point's workspace
            _feasible_vdp(F, xu, False, 0, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            for j in range(D):
                for i in range(K):
                    g0[j * K + i] = _force_grad(F[j * K + i], xu[2 * DK + j * K + i], m[j], cost, tamed)
            Pb[:, :] = sw[0]
            DQb[:, :, :] = sw[1]
            DVb[:, :] = sw[2]
            for c in range(DK):
                Fp[:] = F
                h = (F[c] + hstep * max(1.0, abs(F[c]))) - F[c]
                Fp[c] = F[c] + h
                i0 = c % K
                sw[0][:i0 + 2, :] = Pb[:i0 + 2, :]
                sw[1][:i0, :, :] = DQb[:i0, :, :]
                sw[2][:i0, :] = DVb[:i0, :]
                _feasible_vdp(Fp, xu, False, i0, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost,
                              tamed)
                for j in range(D):
                    for i in range(K):
                        r = j * K + i
                        H[r, c] = (_force_grad(Fp[r], xu[2 * DK + r], m[j], cost, tamed) - g0[r]) / h
            evals += DK + 1
            scale = 0.0
            for r in range(DK):
                for c in range(r):
                    v = 0.5 * (H[r, c] + H[c, r])
                    H[r, c] = v
                    H[c, r] = v
                scale = max(scale, abs(H[r, r]))
            scale = max(scale, 2.2250738585072014e-308)
            if not np.all(np.isfinite(H)):  # a perturbed rollout overflowed: no Newton step to take
                status = 1
                break
            tau = 0.0
            while True:
                Hs[:, :] = H
                for r in range(DK):
                    Hs[r, r] += tau
                if _cholesky(Hs, L):
                    break
                tau = max(10.0 * tau, shift0 * scale)
            for r in range(DK):
                Fp[r] = -g[DK + r]
            _cho_solve(L, Fp, d)
            slope = 0.0
            for r in range(DK):
                slope += g[DK + r] * d[r]
            if not slope < 0.0:
                status = 3
                break
            phi0 = _reduced_cost_vdp(F, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
            a = 1.0
            accepted = -slope <= flat_slope * (1.0 + abs(phi0))  # below the cost's round-off: full step
            if accepted:
                for r in range(DK):
                    Fp[r] = F[r] + d[r]
            while not accepted and a >= min_step:
                for r in range(DK):
                    Fp[r] = F[r] + a * d[r]
                if (_reduced_cost_vdp(Fp, sw, ws, fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed)
                        <= phi0 + c1 * a * slope):
                    accepted = True
                    break
                a *= backtrack
            if not accepted:
                status = 3
                break
            F[:] = Fp
            done += 1
        return x, g, gn, done, status, evals


def make_shooting_kernel(problem, settings, constants):
    """A compiled shooting solve for ``problem``, or None (then the numpy loop runs).

    ``constants`` = :data:`fpirhc.method.optimizer.SHOOTING_CONSTANTS`. Returns
    ``F0 (D K,) -> (x, grad, |grad|, Newton steps, status, gradient evaluations)``.
    """
    kernel = problem._grad_kernel
    if kernel is None:
        return None
    args = kernel.args

    def solve(F0):
        return _shoot_vdp(np.ascontiguousarray(F0, dtype=float), settings.iterations, settings.tol,
                          settings.hessian_step, *constants, *args)

    return solve


def make_feasible_kernel(problem):
    """Compiled ``(F (D K,), polish) -> x`` (HorizonProblem.feasible_point for one F) and
    ``F -> reduced cost``, or None: exposed for tests against the numpy reference."""
    kernel = problem._grad_kernel
    if kernel is None:
        return None
    args = kernel.args
    fixed, qN, dt, m, k, L0, b, a2, sigma, k12, L12, cost, tamed = args
    N, D = qN.shape
    K = N - 2

    def work():
        return _workspace(N, D), _shooting_workspace(N, D)

    def feasible(F, polish=True):
        ws, sw = work()
        x = np.empty(3 * D * K)
        _feasible_vdp(np.ascontiguousarray(F, dtype=float).ravel(), x, polish, 0, sw, ws, *args)
        return x

    def reduced_cost(F):
        ws, sw = work()
        return _reduced_cost_vdp(np.ascontiguousarray(F, dtype=float).ravel(), sw, ws, fixed, qN, dt, m, k, L0, b,
                                 a2, sigma, k12, L12, cost, tamed)

    return feasible, reduced_cost


if HAVE_NUMBA:

    @_jit
    def _track_vdp(z, diffs, k0, dt, e_int, r_def, r_prev, has_prev, pd, pid, t_switch, int_from_start, adaptive,
                   A, Dd, sign, x_star, eps, bound, mm, mk, mL0, mb, ma2, msig, mk12, mL12,
                   xm, xk, xL0, xb, xa2, xsig, xk12, xL12, Zrec, Rrec, Rdes, Rdef, Frec):
        """The K control steps of one horizon (ClosedLoop.run's inner loop with AdaptiveTracker.control,
        its linear deformation, VanDerPolChain.force of the model and euler_step of the exact plant).

        z (2, D) is advanced in place; e_int, r_def, r_prev are the tracker's state, updated in place.
        Returns (steps made, has_prev, diverged).
        """
        K, _, D = diffs.shape
        F0 = np.zeros(D)
        f0 = np.empty(D)
        r = np.empty(D)
        rd = np.empty(D)
        F = np.empty(D)
        e0 = np.empty(D)
        e1 = np.empty(D)
        dq = np.empty((D, D))
        dv = np.empty(D)
        for s in range(K):
            t = (k0 + s) * dt
            use_pid = t >= t_switch - 1e-12
            for j in range(D):
                e0[j] = diffs[s, 0, j] - z[0, j]
                e1[j] = diffs[s, 1, j] - z[1, j]
                if use_pid:
                    rd[j] = diffs[s, 2, j] + pid[0] * e_int[j] + (pid[1] * e0[j] + pid[2] * e1[j])
                else:
                    rd[j] = diffs[s, 2, j] + (pd[0] * e0[j] + pd[1] * e1[j])
            if use_pid or int_from_start:
                for j in range(D):
                    e_int[j] = e_int[j] + dt * e0[j]
            if adaptive and has_prev:
                nh = 0.0
                for j in range(D):
                    nh += (r_prev[j] - rd[j]) ** 2
                nh = math.sqrt(nh)
                c = sign * ((((x_star + A * nh) / 2.0 + Dd) - x_star) / (nh + eps))  # linear map x / 2 + D
                for j in range(D):
                    r_def[j] = r_def[j] + c * (r_prev[j] - rd[j])
            else:
                r_def[:] = rd
            # the model solved for F: F = m (r_def - f(z, 0)) (dr/dF = diag(1 / m))
            _vdp_eval(z[0], z[1], F0, mm, mk, mL0, mb, ma2, msig, mk12, mL12, f0, dq, dv)
            for j in range(D):
                F[j] = mm[j] * (r_def[j] - f0[j])
            _vdp_eval(z[0], z[1], F, xm, xk, xL0, xb, xa2, xsig, xk12, xL12, r, dq, dv)
            Zrec[s, :, :] = z
            Rrec[s, :] = r
            Rdes[s, :] = rd
            Rdef[s, :] = r_def
            Frec[s, :] = F
            r_prev[:] = r
            has_prev = True
            big = 0.0
            fsum = 0.0
            for j in range(D):
                z[0, j] = z[0, j] + dt * z[1, j]
                z[1, j] = z[1, j] + dt * r[j]
                big = max(big, abs(z[0, j]), abs(z[1, j]))
                fsum += F[j]
            if not (big <= bound and np.isfinite(fsum)):
                return s + 1, has_prev, True
        return K, has_prev, False


def make_tracking_kernel(tracker, exact, bound):
    """Compiled K-step inner loop of the closed loop for a chain tracked by ``tracker``, or None.

    Returns ``(z, diffs, k0, Zrec, Rrec, Rdes, Rdef, Frec) -> (z_next, steps, diverged)``; the tracker's
    state (integrated error, last deformed and realised response) is read from and written back to it.
    """
    model = tracker.model
    d = tracker.deformation
    if not (_supported(model) and _supported(exact)) or d.kind != "linear" or model.order != 2:
        return None
    s = tracker.settings
    from .kinematics import pd_gains, pid_gains

    pd, pid = np.ascontiguousarray(pd_gains(2, s.Lambda)), np.ascontiguousarray(pid_gains(2, s.Lambda))
    margs, xargs = _vdp_args(model), _vdp_args(exact)
    consts = (s.t_switch, s.integral_from == "start", bool(s.adaptive), d.A, d.D, d.sign, d.x_star, d.eps,
              float(bound))
    D = model.dof

    def run(z, diffs, k0, Zrec, Rrec, Rdes, Rdef, Frec):
        z = np.array(z, dtype=float)
        e_int = np.array(tracker.e_int, dtype=float)
        has_prev = tracker.r_prev is not None
        r_prev = np.array(tracker.r_prev, dtype=float) if has_prev else np.zeros(D)
        r_def = np.array(tracker.r_def, dtype=float) if tracker.r_def is not None else np.zeros(D)
        steps, has_prev, diverged = _track_vdp(z, np.ascontiguousarray(diffs, dtype=float), k0, tracker.dt, e_int,
                                               r_def, r_prev, has_prev, pd, pid, *consts, *margs, *xargs,
                                               Zrec, Rrec, Rdes, Rdef, Frec)
        tracker.e_int, tracker.r_def = e_int, r_def
        tracker.r_prev = r_prev if has_prev else None
        return z, steps, diverged

    return run


def make_solver_kernel(problem, settings, deformation):
    """A compiled HorizonOptimizer loop for ``problem``, or None (then the Python loop runs).

    Returns a function ``x0 -> (x, g, grad_before, grad_after, iterations, status, J or None, evals)``.
    Only the tanh deformation (the optimisation's) is compiled.
    """
    kernel = problem._grad_kernel
    if kernel is None or deformation.kind != "tanh":
        return None
    rule = {"transpose": 0, "newton": 1, "lm": 2}[settings.rule]
    colour, pattern, ncol = _columns(problem.D, problem.K, problem.n, settings.jacobian)
    args = kernel.args

    def solve(x0):
        x, g, g0, g1, done, status, J, have_J, evals = _solve_vdp(
            np.ascontiguousarray(x0, dtype=float), rule, settings.iterations, settings.jacobian_every, settings.dx,
            deformation.A, deformation.D, deformation.x_star, deformation.sign, deformation.eps, settings.lm_mu,
            colour, pattern, ncol, *args)
        return x, g, g0, g1, done, status, (J if have_J else None), evals

    return solve


@functools.lru_cache(maxsize=64)
def _columns(D: int, K: int, n: int, mode: str):
    """(colour, pattern, ncol) of the perturbation groups: jacobian.coloring, or one column per group."""
    from .jacobian import coloring

    nx = 3 * D * K
    colour, pattern = coloring(D, K, n)
    ncol = int(colour.max()) + 1
    if mode == "full" or (mode == "auto" and ncol >= nx):
        return np.arange(nx), np.ones((nx, nx), dtype=np.bool_), nx
    return colour, pattern, ncol


@functools.lru_cache(maxsize=64)
def _vdp_params(p):
    return (np.asarray(p.m, float), np.asarray(p.k, float), np.asarray(p.L0, float), np.asarray(p.b, float),
            np.asarray(p.a, float) ** 2, float(p.sigma), float(p.k12), float(p.L12))


def _vdp_args(plant):
    """Kernel arguments of a VanDerPolChain (cached per parameter set: a frozen, hashable dataclass)."""
    return _vdp_params(plant.params)


@functools.lru_cache(maxsize=64)
def _cost_args(c):
    """(cost vector, tamed) of HorizonCosts ``c`` for the kernels, or None if they cannot express it."""
    if not (c.C.tamed == c.T.tamed == c.P.tamed and c.C.M == c.T.M == c.P.M and c.C.weight == c.T.weight == 1.0):
        return None
    return np.array([c.C.A, c.C.alpha, c.T.A, c.T.alpha, c.P.A, c.P.alpha, c.P.weight, c.C.M], float), bool(c.C.tamed)


@functools.lru_cache(maxsize=None)
def _is_chain(cls) -> bool:
    from .plant import VanDerPolChain

    return cls is VanDerPolChain


def _supported(plant) -> bool:
    return enabled() and _is_chain(type(plant))


class HorizonKernels:
    """The compiled functions of one HorizonProblem (order-2 chain, kernel-expressible costs).

    Calling the object is ``grad(x)`` (the contract of HorizonProblem.grad); ``cost(x)`` and
    ``points_from_forces(F)`` are HorizonProblem.cost for one x and HorizonProblem.estimate; ``args`` are the
    problem's arguments in the order every kernel of this module takes them.
    """

    __slots__ = ("args", "nx", "qN", "cost_vec", "tamed")

    def __init__(self, problem, cost, tamed):
        self.qN = np.ascontiguousarray(problem.nominal)
        self.cost_vec, self.tamed = cost, tamed
        self.args = (np.ascontiguousarray(problem.fixed), self.qN, problem.dt, *_vdp_args(problem.plant), cost, tamed)
        self.nx = problem.nx

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        nx = self.nx
        if x.ndim == 1:
            G = np.empty(nx)
            _grad_vdp(np.ascontiguousarray(x).reshape(1, nx), *self.args, G.reshape(1, nx))
            return G
        X = np.ascontiguousarray(x.reshape(-1, nx))
        G = np.empty_like(X)
        _grad_vdp(X, *self.args, G)
        return G.reshape(x.shape)

    def cost(self, x):
        return _cost_row(np.ascontiguousarray(x, dtype=float), self.qN, self.cost_vec, self.tamed)

    def points_from_forces(self, F):
        fixed, _, dt, m, k, L0, b, a2, sigma, k12, L12 = self.args[:11]
        return _points_vdp(np.ascontiguousarray(F, dtype=float).ravel(), fixed, dt, m, k, L0, b, a2, sigma, k12, L12)


def make_grad_kernel(problem):
    """The :class:`HorizonKernels` of ``problem`` (callable as grad), or None if it has none."""
    if not _supported(problem.plant):
        return None
    ca = _cost_args(problem.costs)
    if ca is None:
        return None
    return HorizonKernels(problem, *ca)


def make_free_motion_kernel(plant):
    """Compiled ``(z0 (2, D), steps, dt) -> (Z, R)`` of :func:`fpirhc.method.plant.free_motion` for a chain, or None."""
    if not _supported(plant):
        return None
    args = _vdp_args(plant)

    def free_motion(z0, steps, dt):
        D = plant.dof
        Z, R = np.empty((steps + 1, 2, D)), np.empty((steps + 1, D))
        _free_motion_vdp(np.ascontiguousarray(z0, dtype=float), steps, dt, *args, Z, R)
        return Z, R

    return free_motion


def make_response_kernel(plant):
    """A compiled ``response(z, F)`` for one state (n, D) of a VanDerPolChain, or None."""
    if not _supported(plant):
        return None
    args = _vdp_args(plant)

    def response(z, F):
        out = np.empty(plant.dof)
        _vdp_response(z, F, *args, out)  # numba checks dtype/layout; the callers pass float arrays
        return out

    return response

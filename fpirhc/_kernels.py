"""Optional compiled kernels (numba) for the hot path of the paper's plant.

The numpy code in :mod:`fpirhc.horizon` and :mod:`fpirhc.plant` is the reference implementation and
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

__all__ = ["HAVE_NUMBA", "enabled", "make_grad_kernel", "make_response_kernel", "make_solver_kernel"]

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
    def _cost_d(e, A, alpha, M, w, tamed):
        """Derivative of w log(1 + M |e/A|^alpha) (or w |e/A|^alpha): PowerCost.derivative."""
        u = abs(e) / A
        d = alpha * u ** (alpha - 1.0) * np.sign(e) / A
        if tamed:
            d = d * M / (1.0 + M * u ** alpha)
        return w * d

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
                g = ad ** sigma * np.sign(d)
                kd = k12 * sigma * ad ** (sigma - 1.0)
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
                g[DK + j * K + i] = _cost_d(Fi[j], A_f, al_f, M, B_u, tamed) - lam_j / m[j]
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


def _supported(plant) -> bool:
    from .plant import VanDerPolChain

    return enabled() and type(plant) is VanDerPolChain


def make_grad_kernel(problem):
    """A compiled ``grad(x)`` for ``problem`` (same contract as HorizonProblem.grad), or None."""
    if not _supported(problem.plant):
        return None
    ca = _cost_args(problem.costs)
    if ca is None:
        return None
    cost, tamed = ca
    args = _vdp_args(problem.plant)
    fixed = np.ascontiguousarray(problem.fixed)
    qN = np.ascontiguousarray(problem.nominal)
    dt = problem.dt
    nx = problem.nx

    def grad(x):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            G = np.empty(nx)
            _grad_vdp(np.ascontiguousarray(x).reshape(1, nx), fixed, qN, dt, *args, cost, tamed, G.reshape(1, nx))
            return G
        X = np.ascontiguousarray(x.reshape(-1, nx))
        G = np.empty_like(X)
        _grad_vdp(X, fixed, qN, dt, *args, cost, tamed, G)
        return G.reshape(x.shape)

    grad.args = (fixed, qN, dt, *args, cost, tamed)
    return grad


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

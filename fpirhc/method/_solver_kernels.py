"""The horizon solvers, written once for any plant and compiled: the FPI step rules and shooting Newton.

``H`` and ``ws`` are those of :mod:`fpirhc.method._horizon_kernels`. Status codes: :func:`solve_rules`
0 done, 1 non-finite; :func:`solve_shooting` 0 converged, 1 non-finite, 2 iteration limit, 3 line search
failed. :mod:`fpirhc.method.optimizer` turns them into :class:`~fpirhc.method.optimizer.HorizonStatus`.
"""
from __future__ import annotations

import numpy as np

from . import _horizon_kernels as hk
from ._compile import cho_solve, cholesky, jit, norm
from .deformation import step_scale

__all__ = ["solve_rules", "solve_shooting"]

RULE_CODES = {"transpose": 0, "newton": 1, "lm": 2, "gradient": 3, "newton_bounded": 4}
"""The FPI-side rules as :func:`solve_rules` numbers them."""

NEWTON_GROWTH_STOP = 1e6
"""The undamped ``newton`` rule stops (status non-finite) when |grad Psi| exceeds this multiple of its start.
Measured on fig9 horizons: after J is re-estimated at a point where grad Psi sits at the deformed target
r_def, lstsq inverts singular values of J that are forward-difference noise (J is singular in the force
directions, alpha_F = 6 being flat at F = 0), the step leaves along them and |grad Psi| grows geometrically,
to ~1e48 in 21 steps without ever overflowing."""


@jit
def bounded_step(x, h, blocks, nblocks, deform, out):
    """``out = x + sign s(|h_b|) h_b`` per block b of the variables (``blocks[m]`` = the block of variable m):
    Dineva's deformation of each block by its own norm, so each block moves by less than F(inf) - x*."""
    kind, A, Dd, x_star, sign, eps = deform
    nrm = np.zeros(nblocks)
    for m in range(x.size):
        nrm[blocks[m]] += h[m] * h[m]
    for b in range(nblocks):
        nrm[b] = sign * step_scale(kind, A, Dd, x_star, eps, np.sqrt(nrm[b]))
    for m in range(x.size):
        out[m] = x[m] + nrm[blocks[m]] * h[m]


@jit
def solve_rules(H, x0, rule, iterations, jac_every, dx, deform, lm_mu, colour, pattern, ncol, blocks, nblocks):
    """``iterations`` steps of one rule from x0; ``deform = (kind, A, D, x_star, sign, eps)`` of the tanh map.

    - transpose (0): ``h = J^T g``, ``x <- x + sign s(|h|) h`` (:func:`bounded_step`, per block);
    - newton (1): ``r_def <- r_def + sign s(|g|) g``, ``x <- x + lstsq(J, r_def - g)``; stops (non-finite)
      when |g| exceeds :data:`NEWTON_GROWTH_STOP` times its start;
    - lm (2): ``x <- x - (J^T J + mu I)^-1 J^T g``, accepted if |g| drops (mu / 3), else rejected (mu * 4);
    - gradient (3): ``h = g`` (no J), the bounded step;
    - newton_bounded (4): ``h = lstsq(J, g)``, the bounded step.

    J is re-estimated every ``jac_every`` steps from step 0. A step with a non-finite gradient is not taken.
    Returns (x, g, |g| before, |g| after, steps, status, J, J estimated, gradient evaluations).
    """
    fixed, qN = H[2], H[3]
    ws = hk.workspace(qN.shape[0], fixed.shape[1], fixed.shape[0])
    kind, A, Dd, x_star, sign, eps = deform
    nx = x0.size
    x = x0.copy()
    g = np.empty(nx)
    g_new = np.empty(nx)
    hk.grad_into(H, ws, x, g)
    gnorm0 = norm(g)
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
        if it % jac_every == 0 and rule != 3:
            hk.jacobian_into(H, ws, x, g, dx, colour, pattern, ncol, J)
            have_J = True
            evals += ncol
            if rule == 2:
                JtJ = J.T @ J
                if mu < 0.0:
                    mu = lm_mu * max(np.max(np.diag(JtJ)), 1.0)
        if rule == 0 or rule == 3 or rule == 4:
            if rule == 0:
                h = J.T @ g
            elif rule == 3:
                h = g.copy()
            else:
                h = np.linalg.lstsq(J, g, rcond)[0]
            x_new = np.empty(nx)
            bounded_step(x, h, blocks, nblocks, deform, x_new)
        elif rule == 1:
            r_def = r_def + sign * step_scale(kind, A, Dd, x_star, eps, norm(g)) * g
            x_new = x + np.linalg.lstsq(J, r_def - g, rcond)[0]
        else:
            M = JtJ.copy()
            for i in range(nx):
                M[i, i] += mu
            x_new = x - np.linalg.solve(M, J.T @ g)
        hk.grad_into(H, ws, x_new, g_new)
        evals += 1
        done = it + 1
        gnorm_new = norm(g_new)
        if not np.isfinite(gnorm_new) or (rule == 1 and gnorm_new > NEWTON_GROWTH_STOP * gnorm0):
            status = 1
            break
        if rule == 2:
            if gnorm_new < gnorm:
                mu /= 3.0
            else:
                mu *= 4.0
                continue
        x = x_new
        g[:] = g_new
        gnorm = gnorm_new
    return x, g, gnorm0, gnorm, done, status, J, have_J, evals


@jit
def solve_shooting(H, F0, iterations, tol, hstep, shift0, c1, backtrack, min_step, flat_slope):
    """Damped Newton on the reduced cost ``F -> cost(rollout(F), F)`` from F0 (D K).

    Each step: the polished feasible point of F (every iterate satisfies the constraints, lambda from the
    adjoint), |grad Psi| <= tol stops; the Hessian of the reduced gradient (the F block of grad Psi) by
    forward differences, a column perturbing F(j, i) restarting the rollout at constraint i; a multiple of I
    (``shift0`` max |diag H|, then x10) added until Cholesky succeeds; Armijo backtracking on the reduced
    cost, or the full step when the predicted decrease is below the cost's round-off.
    Returns (x, g, |g|, Newton steps, status, gradient evaluations).
    """
    fixed, qN = H[2], H[3]
    n, D = fixed.shape
    N = qN.shape[0]
    K = N - n
    DK = D * K
    nx = 3 * DK
    ws = hk.workspace(N, D, n)
    Pb, DZb, DFb = np.empty((N, D)), np.empty((K, D, n, D)), np.empty((K, D, D))
    F = F0.copy()
    x = np.empty(nx)
    xu = np.empty(nx)
    g = np.empty(nx)
    g0 = np.empty(DK)
    gc = np.empty(DK)
    H2 = np.empty((DK, DK))
    Hs = np.empty((DK, DK))
    L = np.empty((DK, DK))
    d = np.empty(DK)
    Fp = np.empty(DK)
    evals = 0
    done = 0
    gn = 0.0
    status = 2
    while True:
        hk.feasible_into(H, ws, F, x, True, 0)
        F[:] = x[DK:2 * DK]
        hk.grad_into(H, ws, x, g)
        evals += 2
        gn = norm(g)
        if not np.isfinite(gn):
            status = 1
            break
        if gn <= tol:
            status = 0
            break
        if done == iterations:
            status = 2
            break
        # forward-difference Hessian of the reduced gradient at unpolished feasible points
        hk.feasible_into(H, ws, F, xu, False, 0)
        hk.force_grad_into(H, ws, F, xu[2 * DK:], g0)
        Pb[:, :] = ws[0]
        DZb[:] = ws[7]
        DFb[:] = ws[8]
        for c in range(DK):
            Fp[:] = F
            h = (F[c] + hstep * max(1.0, abs(F[c]))) - F[c]
            Fp[c] = F[c] + h
            i0 = c % K
            ws[0][:i0 + n, :] = Pb[:i0 + n, :]
            ws[7][:i0] = DZb[:i0]
            ws[8][:i0] = DFb[:i0]
            hk.feasible_into(H, ws, Fp, xu, False, i0)
            hk.force_grad_into(H, ws, Fp, xu[2 * DK:], gc)
            for r in range(DK):
                H2[r, c] = (gc[r] - g0[r]) / h
        evals += DK + 1
        scale = 0.0
        for r in range(DK):
            for c in range(r):
                v = 0.5 * (H2[r, c] + H2[c, r])
                H2[r, c] = v
                H2[c, r] = v
            scale = max(scale, abs(H2[r, r]))
        scale = max(scale, 2.2250738585072014e-308)
        if not np.all(np.isfinite(H2)):  # a perturbed rollout overflowed: no Newton step to take
            status = 1
            break
        tau = 0.0
        while True:
            Hs[:, :] = H2
            for r in range(DK):
                Hs[r, r] += tau
            if cholesky(Hs, L):
                break
            tau = max(10.0 * tau, shift0 * scale)
        for r in range(DK):
            Fp[r] = -g[DK + r]
        cho_solve(L, Fp, d)
        slope = 0.0
        for r in range(DK):
            slope += g[DK + r] * d[r]
        if not slope < 0.0:
            status = 3
            break
        phi0 = hk.reduced_cost(H, ws, F)
        a = 1.0
        accepted = -slope <= flat_slope * (1.0 + abs(phi0))  # below the cost's round-off: full step
        if accepted:
            for r in range(DK):
                Fp[r] = F[r] + d[r]
        while not accepted and a >= min_step:
            for r in range(DK):
                Fp[r] = F[r] + a * d[r]
            if hk.reduced_cost(H, ws, Fp) <= phi0 + c1 * a * slope:
                accepted = True
                break
            a *= backtrack
        if not accepted:
            status = 3
            break
        F[:] = Fp
        done += 1
    return x, g, gn, done, status, evals


"""The horizon solvers, written once for any plant and compiled: the FPI step rules and shooting Newton.

``H`` and ``ws`` are those of :mod:`fpirhc.method._horizon_kernels`. Status codes: :func:`solve_rules`
0 done, 1 non-finite; :func:`solve_shooting` 0 converged, 1 non-finite, 2 iteration limit, 3 line search
failed, 4 stalled (``stall`` > 0 only). :mod:`fpirhc.method.optimizer` turns them into
:class:`~fpirhc.method.optimizer.HorizonStatus`.
"""
from __future__ import annotations

import numpy as np

from . import _hessian_kernels as hx
from . import _horizon_kernels as hk
from . import _riccati_kernels as rx
from . import _jacobian_kernels as jk
from ._compile import cho_solve, cholesky, jit, norm, symmetrise
from ._eigen_kernels import gram_eigenvalues
from .deformation import step_scale

__all__ = ["solve_rules", "solve_shooting"]

POLISH_AT = 100.0
"""exact: |grad Psi| (at the polished feasible point) is evaluated once the reduced gradient at the plain rollout
is below POLISH_AT tol; above, the Newton step is taken from the rollout and its adjoint alone."""
STALL_FACTOR = 0.5
"""The stall rule (``stall`` > 0, ``optimizer.stop=stall``): |grad Psi| must fall below this times its reference
value within ``stall`` Newton steps, or the solve stops (status 4); the reference is the first polished |grad Psi|
within POLISH_AT tol, then each value that fell below it by this factor."""
DAMP_DOWN, DAMP_UP = 0.2, 5.0
"""The exact-Hessian Newton step's damping mu (Levenberg-Marquardt, of the convex model) times these after a
full / a backtracked step."""
SHIFT_START, SHIFT_GROWTH, SHIFT_DECAY, SHIFT_CAP = 1e-4, 10.0, 1.0 / 3.0, 1e10
"""``optimizer.indefinite=shift`` (``indefinite`` = 1): an exact step refused (for inertia or for the trust radius)
is retried as H + delta I, delta starting at SHIFT_START s (s = max |diag Quu| of the stage the recursion stopped at:
the refusing one, or stage 0 after a step refused for the radius; IPOPT's delta_0 = 1e-4) or, once a shift has
succeeded in this solve, at SHIFT_DECAY times the last successful delta (IPOPT's kappa_minus), times SHIFT_GROWTH
until the shifted step is positive definite and within the trust radius; past SHIFT_CAP s the convex model takes
the step as under 'convex'."""

RULE_CODES = {"transpose": 0, "newton": 1, "lm": 2, "gradient": 3, "newton_bounded": 4}
"""The FPI-side rules as :func:`solve_rules` numbers them."""

NEWTON_GROWTH_STOP = 1e6
"""The undamped ``newton`` rule stops (status non-finite) when |grad Psi| exceeds this multiple of its start.
Measured on fig9 horizons: after J is re-estimated at a point where grad Psi sits at the deformed target
r_def, lstsq inverts singular values of J that are forward-difference noise (J is singular in the force
directions, alpha_F = 6 being flat at F = 0), the step leaves along them and |grad Psi| grows geometrically,
to ~1e48 in 21 steps without ever overflowing."""


@jit
def transposed_times(J, g, out):
    """``out = J^T g`` for a square J, summed over the rows of J in order."""
    n = g.size
    out[:] = 0.0
    for r in range(n):
        gr = g[r]
        for c in range(n):
            out[c] += J[r, c] * gr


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
def solve_rules(H, f2, x0, rule, iterations, jac_every, dx, exact_J, deform, lm_mu, colour, pattern, ncol, blocks,
                nblocks, record):
    """``iterations`` steps of one rule from x0; ``deform = (kind, A, D, x_star, sign, eps)`` of the tanh map.

    - transpose (0): ``h = J^T g``, ``x <- x + sign s(|h|) h`` (:func:`bounded_step`, per block);
    - newton (1): ``r_def <- r_def + sign s(|g|) g``, ``x <- x + lstsq(J, r_def - g)``; stops (non-finite)
      when |g| exceeds :data:`NEWTON_GROWTH_STOP` times its start;
    - lm (2): ``x <- x - (J^T J + mu I)^-1 J^T g``, accepted if |g| drops (mu / 3), else rejected (mu * 4);
    - gradient (3): ``h = g`` (no J), the bounded step;
    - newton_bounded (4): ``h = lstsq(J, g)``, the bounded step.

    J is re-estimated every ``jac_every`` steps from step 0: forward differences (``dx``, the colouring), or with
    ``exact_J`` the analytic J (:func:`_jacobian_kernels.jacobian_exact_into`, the second plant function
    ``f2``; one evaluation). A step with a non-finite gradient is not taken.
    Returns (x, g, |g| before, |g| after, steps, status, J, J estimated, gradient evaluations, eigenvalues of
    J^T J (ascending; empty unless ``record`` and J was estimated), C + T + P at x, |c| at x): what the
    solution records, computed here rather than by further calls from Python.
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
    h = np.empty(nx)
    x_spare = np.empty(nx)
    fresh = True  # ws holds the plant's partials at x and g is grad Psi there (what jacobian_into may reuse)
    for it in range(iterations):
        if it % jac_every == 0 and rule != 3:
            evals += jk.estimate_jacobian(H, f2, ws, x, g, dx, exact_J, colour, pattern, ncol, J, fresh)
            have_J = True
            if rule == 2:
                JtJ = J.T @ J
                if mu < 0.0:
                    mu = lm_mu * max(np.max(np.diag(JtJ)), 1.0)
        if rule == 0 or rule == 3 or rule == 4:
            if rule == 0:
                transposed_times(J, g, h)
            elif rule == 3:
                h[:] = g
            else:
                h[:] = np.linalg.lstsq(J, g, rcond)[0]
            x_new = x_spare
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
        fresh = False  # ws holds x_new's partials until x_new is accepted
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
        x_spare = x  # the previous iterate's buffer takes the next trial
        x = x_new
        g[:] = g_new
        gnorm = gnorm_new
        fresh = True
    eig, cost, rnorm = _record(H, ws, x, g, J, record and have_J)
    return x, g, gnorm0, gnorm, done, status, J, have_J, evals, eig, cost, rnorm


@jit
def _record(H, ws, x, g, J, eigenvalues):
    """What a solution records besides x and g: the eigenvalues of J^T J (ascending; empty unless
    ``eigenvalues``; all nan when J is not finite: an overflowing iterate has no spectrum), C + T + P at x and
    |c| (the lambda block of g)."""
    eig = gram_eigenvalues(J) if eigenvalues else np.zeros(0)
    DK = x.size // 3
    return eig, hk.cost_of(H, ws, x), norm(g[2 * DK:])


@jit
def solve_shooting(H, f2, x0, iterations, tol, exact, hstep, record, dx, exact_J, colour, pattern, ncol, tau, shift0,
                   c1, backtrack, min_step, flat_slope, stall, indefinite):
    """Damped Newton on the reduced cost ``F -> cost(rollout(F), F)`` from the forces F0 of x0 (|grad Psi| at x0
    is the record's 'before').

    Each step: the polished feasible point of F (every iterate satisfies the constraints, lambda from the
    adjoint), |grad Psi| <= tol stops; with ``stall`` > 0 (``optimizer.stop=stall``) so does a |grad Psi| <=
    POLISH_AT tol that has not fallen below STALL_FACTOR times its reference in ``stall`` Newton steps (status 4:
    the round-off floor; ``stall`` = 0 leaves the rule |grad Psi| <= tol alone); then the Newton direction, either

    - ``exact``: the exact Hessian through the Riccati recursion of :func:`_riccati_kernels.newton_step` (the
      second plant function f2; O(N)); where it is not positive definite (``tau`` the relative pivot margin)
      or its step is longer (max |dF|) than the trust radius (A_P at first, then twice the last full step or
      the last backtracked step's length), the convex model damped by mu I in a second O(N) pass (mu starts at
      max |grad_F| / A_P, a gradient step of about the force scale, falls x DAMP_DOWN after a full step,
      rises x DAMP_UP after a backtracked one); with ``indefinite`` = 1 (``optimizer.indefinite=shift``) a
      refused exact step is first retried as H + delta I (inertia correction, see SHIFT_START: delta grown x
      SHIFT_GROWTH while the shifted Hessian is refused or its step exceeds the trust radius, the convex model
      only past SHIFT_CAP; a solve with no step refused is the same under both), or
    - forward differences of the reduced gradient (the F block of grad Psi), a column perturbing F(j, i)
      restarting the rollout at constraint i, a multiple of I (``shift0`` max |diag H|, then x10) added until
      Cholesky succeeds (O(N^2) columns of O(N), O(N^3) per factorisation);

    and Armijo backtracking on the reduced cost, or the full step when the predicted decrease is below the
    cost's round-off. With ``record``, the forward-difference Jacobian of grad Psi at the last x (``dx``,
    colouring as :func:`_jacobian_kernels.jacobian_into`; the exact J with ``exact_J``) for the eigenvalue
    record. Returns (x, g, |g| at x0, |g|, Newton steps, status, gradient evaluations (the exact Hessian and
    the exact J count as one each), J, J estimated, eigenvalues of J^T J, C + T + P, |c|).
    """
    fixed, qN = H[2], H[3]
    n, D = fixed.shape
    N = qN.shape[0]
    K = N - n
    DK = D * K
    nx = 3 * DK
    ws = hk.workspace(N, D, n)
    hws = hx.hessian_workspace(N, D, n)
    Pb, DZb, DFb = np.empty((N, D)), np.empty((K, D, n, D)), np.empty((K, D, D))
    g = np.empty(nx)
    hk.grad_into(H, ws, x0, g)
    gnorm0 = norm(g)
    F = x0[DK:2 * DK].copy()
    x = np.empty(nx)
    xu = np.empty(nx)
    g0 = np.empty(DK)
    gc = np.empty(DK)
    m = 1 if exact else DK  # the dense matrices of the forward-difference Hessian
    H2 = np.empty((m, m))
    Hs = np.empty((m, m))
    L = np.empty((m, m))
    d = np.empty(DK)
    Fp = np.empty(DK)
    evals = 1
    done = 0
    gn = 0.0
    status = 2
    mu = -1.0
    radius = -1.0  # exact: the longest exact Newton step taken (max |dF|), A_P at first
    damped = False
    delta = 0.0  # optimizer.indefinite=shift: the last successful shift of the exact Hessian (0: none yet)
    fresh = False  # ws holds the rollout of F (the line search's last trial was the accepted one)
    gF = np.empty(DK)
    ref, since = np.inf, 0  # the stall rule's reference |grad Psi| and the Newton step it was set at
    while True:
        full = True
        if exact:  # the reduced gradient at the rollout first; grad Psi at the polished point only near the end
            hk.feasible_into(H, ws, F, x, False, K if fresh else 0)
            hk.force_grad_into(H, ws, F, x[2 * DK:], gF)
            evals += 1
            gn = norm(gF)
            full = not np.isfinite(gn) or gn <= POLISH_AT * tol or done == iterations
            if full:
                hk.feasible_into(H, ws, F, x, True, K)
            else:
                g[DK:2 * DK] = gF
        else:
            hk.feasible_into(H, ws, F, x, True, K if fresh else 0)
        if full:
            F[:] = x[DK:2 * DK]
            hk.grad_into(H, ws, x, g)
            evals += 2
            gn = norm(g)
        if not np.isfinite(gn):
            status = 1
            break
        if full and gn <= tol:
            status = 0
            break
        if stall > 0 and full and gn <= POLISH_AT * tol:  # optimizer.stop=stall: no fall by STALL_FACTOR in stall steps
            if gn < STALL_FACTOR * ref:
                ref, since = gn, done
            elif done - since >= stall:
                status = 4
                break
        if done == iterations:
            status = 2
            break
        if exact:
            damped = rx.newton_step(H, f2, ws, hws, F, x[2 * DK:], tau, 0.0, False, d) < 0
            if not damped:  # a minimiser's Hessian, but its step must stay within the trust radius
                if radius < 0.0:
                    radius = H[5][2, 0]
                big = 0.0
                for r in range(DK):
                    big = max(big, abs(d[r]))
                damped = big > radius
            if damped and indefinite == 1:  # refused: H + delta I (IPOPT's inertia correction; the radius too)
                Quu = hws[14]  # the Quu of the stage the recursion stopped at
                hs = 1e-300
                for r in range(D):
                    hs = max(hs, abs(Quu[r, r]))
                if radius < 0.0:
                    radius = H[5][2, 0]
                trial = delta * SHIFT_DECAY if delta > 0.0 else SHIFT_START * hs
                while trial <= SHIFT_CAP * hs:
                    if rx.newton_step(H, f2, ws, hws, F, x[2 * DK:], tau, trial, False, d) == 0:
                        big = 0.0
                        for r in range(DK):
                            big = max(big, abs(d[r]))
                        if big <= radius:
                            damped = False
                            delta = trial
                            break
                    trial *= SHIFT_GROWTH
            if damped:  # not a minimiser's Hessian or too long a step: the convex model, Levenberg-Marquardt damped
                if mu < 0.0:  # first damping: a gradient step of about the force scale A_P
                    mu = 0.0
                    for r in range(DK):
                        mu = max(mu, abs(g[DK + r]))
                    mu /= H[5][2, 0]
                rx.newton_step(H, f2, ws, hws, F, x[2 * DK:], tau, mu, True, d)
            evals += 1
            if not np.all(np.isfinite(d)):
                status = 1
                break
        else:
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
            scale = max(symmetrise(H2, DK), 2.2250738585072014e-308)
            if not np.all(np.isfinite(H2)):  # a perturbed rollout overflowed: no Newton step to take
                status = 1
                break
            shift = 0.0
            while True:
                Hs[:, :] = H2
                for r in range(DK):
                    Hs[r, r] += shift
                if cholesky(Hs, L):
                    break
                shift = max(10.0 * shift, shift0 * scale)
            for r in range(DK):
                Fp[r] = -g[DK + r]
            cho_solve(L, Fp, d)
        slope = 0.0
        for r in range(DK):
            slope += g[DK + r] * d[r]
        if not slope < 0.0:
            status = 3
            break
        phi0 = hk.cost_of(H, ws, x) if exact else hk.reduced_cost(H, ws, F)  # exact: x is F's feasible point
        a = 1.0
        accepted = -slope <= flat_slope * (1.0 + abs(phi0))  # below the cost's round-off: full step
        fresh = False
        if accepted:
            for r in range(DK):
                Fp[r] = F[r] + d[r]
        while not accepted and a >= min_step:
            for r in range(DK):
                Fp[r] = F[r] + a * d[r]
            if hk.reduced_cost(H, ws, Fp) <= phi0 + c1 * a * slope:
                accepted = True
                fresh = True
                break
            a *= backtrack
        if not accepted:
            status = 3
            break
        F[:] = Fp
        done += 1
        if exact:  # damping: less after a full step, more after a backtracked one; the radius: the step taken
            step = 0.0
            for r in range(DK):
                step = max(step, abs(a * d[r]))
            if radius < 0.0:
                radius = H[5][2, 0]
            radius = max(radius, 2.0 * step) if a == 1.0 else step
            if damped:
                mu = mu * DAMP_DOWN if a == 1.0 else mu * DAMP_UP
    J = np.zeros((nx, nx) if record else (1, 1))
    if record:
        # converged, stalled or out of steps: the loop ended straight after grad Psi at x, so ws holds x's partials
        at_x = status == 0 or status == 2 or status == 4
        evals += jk.estimate_jacobian(H, f2, ws, x, g, dx, exact_J, colour, pattern, ncol, J, at_x)
    eig, cost, rnorm = _record(H, ws, x, g, J, record)
    return x, g, gnorm0, gn, done, status, evals, J, record, eig, cost, rnorm


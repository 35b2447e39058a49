"""The receding-horizon loop, compiled: each horizon built from the plant's state, solved, tracked, recorded.

:class:`fpirhc.method.closed_loop.ClosedLoop` calls :func:`run_horizons` for a chunk of horizons at a time (one
call per chunk, not several per horizon: from Python, each kernel call costs a few microseconds and numba
types the plant function again on every one, which at the paper's N = 6 added about half again to the
horizon's arithmetic). A horizon is three steps:

1. :func:`horizon_begin`: its state (the plant's, or the previous plan's at this time, ``chain``), the nominal at
   its grid points and its start point x0 (the paper's, or the previous solution shifted, ``warm_start``);
2. the solve, by :func:`fpirhc.method._solver_kernels.solve_rules` or ``solve_shooting``; the IPOPT reference is
   not compiled, so with ``optimizer.rule=ipopt`` the closed loop makes the same three steps from Python;
3. :func:`horizon_end`: the trajectory to track (``tracking.target``) and its differences, the records, and the
   horizon's plant steps under the tracker (or, ``tracking.mode=direct``, under the optimal forces).

Arguments shared by the three (built once per run by the closed loop):

- ``plants = (mf, mp, xf, xp, f2)``: the model's plant function and parameters, the exact plant's, and the
  model's second plant function;
- ``consts = (S_c, Fm_c, E_c, S_f, Fm_f, E_f, S_dt, cm)``: on the horizon's grid (spacing r dt) and on the plant's
  (dt), the constraint's stencils, the fixed points' matrix and the extras E
  (:func:`fpirhc.method._horizon_kernels.horizon_state_into` fills row 1 per horizon); the difference stencils at
  dt; the costs;
- ``plan``: int64 codes in the order of :data:`PLAN_FIELDS`;
- ``prev = (q_opt (N, D), q_est (span + n, D), F (D K), lam (D K), have (1,))``: the last solved horizon.
"""
from __future__ import annotations

import numpy as np

from . import _horizon_kernels as hk
from . import _solver_kernels as sk
from ._compile import jit, matmul_into
from .plant import open_loop_into
from .tracking import track_steps

__all__ = ["horizon_begin", "horizon_end", "run_horizons", "PLAN_FIELDS",
           "CHAIN_CODES", "TARGET_CODES", "STATUS_NAMES", "RULE_NONE", "RULE_SHOOTING", "RULE_EXTERNAL"]

PLAN_FIELDS = ("chain", "target", "direct", "integral_nominal", "warm", "r", "step", "N", "rule")
"""The order of the closed loop's ``plan`` codes."""
(CHAIN, TARGET, DIRECT, INT_NOMINAL, WARM, RATIO, STEP, NPTS, RULE) = range(len(PLAN_FIELDS))
CHAIN_CODES = {"plant": 0, "estimated": 1, "optimized": 2}
TARGET_CODES = {"nominal": 0, "optimized": 1, "estimated": 2, "predicted": 3}
RULE_NONE, RULE_SHOOTING, RULE_EXTERNAL = -1, 5, 6
"""Rule codes besides :data:`fpirhc.method._solver_kernels.RULE_CODES`: no solve (the nominal is tracked),
shooting, and a solve made outside the kernels (IPOPT)."""
STATUS_NAMES = {-1: "skipped", 0: "done", 1: "nonfinite", 2: "not_converged", 3: "solver_failed", 4: "stalled"}
"""The horizon record's status codes (the values of :class:`fpirhc.method.optimizer.HorizonStatus`)."""
N_STATS = 7
"""Columns of the horizon record's statistics: |grad Psi| before and after, steps, |c|, cost, status, evaluations."""


@jit
def _start_into(plan, S_dt, z, prev, start):
    """The horizon's state: the plant's, or (``chain``) the previous plan's estimated or optimised points at
    this time turned into a state by the difference stencils at dt."""
    n = z.shape[0]
    step = plan[STEP]
    if plan[CHAIN] == 0 or prev[4][0] == 0.0:
        start[:, :] = z
        return
    pts = prev[1] if plan[CHAIN] == 1 else prev[0]
    matmul_into(S_dt[:n, :n], pts[step:step + n], start)


@jit
def horizon_begin(plan, consts, qN, z, prev, h, start, nominal, x0):
    """Step 1 of horizon h: its state into ``start`` (n, D), the nominal at its N grid points into ``nominal``
    and its start point into x0: the paper's (q = nominal, F = 0, lambda = 0), or with ``warm_start=shift`` the
    previous horizon's forces and multipliers shifted by the steps between horizons (the last one repeated)."""
    n, D = z.shape
    r, step, N = plan[RATIO], plan[STEP], plan[NPTS]
    K = N - n
    DK = D * K
    k0 = h * step
    _start_into(plan, consts[6], z, prev, start)
    for i in range(N):
        nominal[i] = qN[k0 + i * r]
    for j in range(D):
        for i in range(K):
            x0[j * K + i] = nominal[n + i, j]
    x0[DK:] = 0.0
    if plan[WARM] != 0 and prev[4][0] != 0.0:
        s = step // r
        for j in range(D):
            for i in range(K):
                src = j * K + min(i + s, K - 1)
                x0[DK + j * K + i] = prev[2][src]
                x0[2 * DK + j * K + i] = prev[3][src]


@jit
def horizon_end(plants, consts, plan, tracker, qN, z, prev, rec, Zrec, hrec, h, start, nominal, x, stats, eig, neig):
    """Step 3 of horizon h (``start`` and ``nominal`` as :func:`horizon_begin` left them), solved at x
    (``plan[RULE]`` = :data:`RULE_NONE`: not solved, the nominal tracked):
    its record (``stats`` as :data:`N_STATS`, the first ``neig`` of ``eig``), the trajectory to track, and the
    horizon's plant steps. Returns (steps made, diverged)."""
    mf, mp, xf, xp = plants[0], plants[1], plants[2], plants[3]
    S_c, Fm_c, E_c, S_f, Fm_f, E_f, S_dt, cm = consts
    tc, pd, pid, state, bound = tracker
    n, D = z.shape
    r, step, N, target = plan[RATIO], plan[STEP], plan[NPTS], plan[TARGET]
    K = N - n
    DK = D * K
    span = K * r
    k0 = h * step
    m = min(step, Zrec.shape[0] - k0)  # the plant steps this horizon applies: fewer in a last one cut to fit T
    dt = tc[9]
    stat_rec, F_rec, lam_rec, eig_rec, neig_rec = hrec
    stat_rec[h, :] = stats
    neig_rec[h] = neig
    eig_rec[h, :neig] = eig[:neig]
    R_est, Q_track, Q_opt, Q_est, F_opt_rec, Lam_rec = rec[3], rec[4], rec[5], rec[6], rec[8], rec[9]
    track = np.empty((span + n, D))
    if target == 0:
        F_rec[h, :] = np.nan
        lam_rec[h, :] = np.nan
        track[:, :] = qN[k0:k0 + span + n]
    else:
        F_rec[h, :] = x[DK:2 * DK]
        lam_rec[h, :] = x[2 * DK:]
        Hc = hk.horizon_tuple(mf, mp, cm, S_c, Fm_c, E_c, start, dt * r, nominal, np.empty((n, D)),
                              np.empty(E_c.shape))
        Hf = hk.horizon_tuple(mf, mp, cm, S_f, Fm_f, E_f, start, dt, np.ascontiguousarray(qN[k0:k0 + span + n]),
                           np.empty((n, D)), np.empty(E_f.shape))
        q_opt, q_est = prev[0], prev[1]
        q_opt[:n] = Hc[2]
        for j in range(D):
            for i in range(K):
                q_opt[n + i, j] = x[j * K + i]
        Fh = np.empty(D * span)  # the forces at dt: each held for r plant steps
        for j in range(D):
            for i in range(span):
                Fh[j * span + i] = x[DK + j * K + i // r]
        hk.rollout_points(Hf, Fh, q_est)
        if target == 1:
            track[:, :] = q_opt
        elif target == 2:
            track[:, :] = q_est
        else:  # predicted: q(i+n) from the model's step at the qOpt points i..i+n-1
            track[:, :] = q_opt
            g = np.empty(3 * DK)
            ws = hk.workspace(N, D, n)
            hk.grad_into(Hc, ws, x, g)
            for j in range(D):
                for i in range(K):
                    track[n + i, j] -= g[2 * DK + j * K + i] / (S_c[n, n] * E_c[0, j])
        prev[2][:] = x[DK:2 * DK]
        prev[3][:] = x[2 * DK:]
        prev[4][0] = 1.0
        for s in range(0, m, r):  # the plant steps that are points of the horizon's grid
            Q_opt[k0 + s] = q_opt[s // r]
    diffs = np.empty((span, n + 1, D))
    hk.differences_into(track, S_dt, diffs)
    for s in range(m):
        R_est[k0 + s] = diffs[s, n]
        Q_track[k0 + s] = track[s]
        for j in range(D):
            F_opt_rec[k0 + s, j] = F_rec[h, j * K + s // r]
            Lam_rec[k0 + s, j] = lam_rec[h, j * K + s // r]
        if target != 0:
            Q_est[k0 + s] = prev[1][s]
    rows = slice(k0, k0 + m)
    if plan[DIRECT] != 0:  # classical RHC: the optimal forces, held for r plant steps, go to the plant
        Fseq = np.empty((m, D))
        for s in range(m):
            Fseq[s] = F_opt_rec[k0 + s]
        return open_loop_into(xf, xp, z, Fseq, dt, bound, Zrec[rows], rec[0][rows], rec[7][rows])
    refs = np.empty((m, D))
    for s in range(m):
        refs[s] = qN[k0 + s] if plan[INT_NOMINAL] != 0 else diffs[s, 0]
    return track_steps(mf, mp, xf, xp, tc, pd, pid, z, diffs[:m], refs, k0, state, bound, Zrec[rows],
                       rec[0][rows], rec[1][rows], rec[2][rows], rec[7][rows])


@jit
def run_horizons(plants, consts, plan, solver, tracker, qN, z, prev, rec, Zrec, hrec, h0, h1):
    """Horizons h0..h1-1 (rules and shooting; ``solver`` as :class:`fpirhc.method.closed_loop.ClosedLoop` packs
    it). Returns (horizons recorded, the last plant step made, diverged)."""
    mf, mp, f2 = plants[0], plants[1], plants[4]
    S_c, Fm_c, E_c, cm = consts[0], consts[1], consts[2], consts[7]
    (iterations, jac_every, dx, exact_J, deform, lm_mu, colour, pattern, ncol, blocks, nblocks, record, tol,
     hessian_exact, hstep, sc) = solver
    dt = tracker[0][9]
    n, D = z.shape
    r, step, N, rule = plan[RATIO], plan[STEP], plan[NPTS], plan[RULE]
    nx = 3 * D * (N - n)
    start, nominal, fixed, E = np.empty((n, D)), np.empty((N, D)), np.empty((n, D)), np.empty(E_c.shape)
    x0 = np.empty(nx)
    stats = np.empty(N_STATS)
    k = h0 * step - 1
    for h in range(h0, h1):
        horizon_begin(plan, consts, qN, z, prev, h, start, nominal, x0)
        if rule == RULE_NONE:
            stats[:] = np.nan
            stats[2], stats[5], stats[6] = 0.0, -1.0, 0.0
            x, eig, neig = x0, np.zeros(0), 0
        else:
            H = hk.horizon_tuple(mf, mp, cm, S_c, Fm_c, E_c, start, dt * r, nominal, fixed, E)
            if rule == RULE_SHOOTING:
                x, g, gnorm0, gnorm, done, code, evals, J, have_J, eig, cost, rnorm = sk.solve_shooting(
                    H, f2, x0, iterations, tol, hessian_exact, hstep, record, dx, exact_J, colour, pattern, ncol,
                    sc[0], sc[1], sc[2], sc[3], sc[4], sc[5], sc[6], sc[7])
                if code == 3:  # line search failed: not converged (3 is IPOPT's failure in the record)
                    code = 2
            else:
                x, g, gnorm0, gnorm, done, code, J, have_J, evals, eig, cost, rnorm = sk.solve_rules(
                    H, f2, x0, rule, iterations, jac_every, dx, exact_J, deform, lm_mu, colour, pattern, ncol,
                    blocks, nblocks, record)
            neig = eig.size if (have_J and record) else 0
            stats[0], stats[1], stats[2], stats[3], stats[4] = gnorm0, gnorm, done, rnorm, cost
            stats[5], stats[6] = code, evals
        made, diverged = horizon_end(plants, consts, plan, tracker, qN, z, prev, rec, Zrec, hrec, h, start,
                                     nominal, x, stats, eig, neig)
        k = h * step + made - 1
        if diverged:
            return h + 1, k, True
    return h1, k, False

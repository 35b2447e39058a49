"""The closed loop as the package ran it before the loop was compiled: one Python iteration per horizon.

It calls the package's public objects (HorizonProblem, HorizonOptimizer, the tracker, open_loop) in the order
the compiled loop (fpirhc/method/_loop_kernels.py) does its work, so the two must agree bit for bit; the math
inside those objects is checked elsewhere (the numpy oracle, test_oracle.py). The one change from the old
code: the chained start ``S_dt[:n, :n] @ pts`` is summed term by term, because numpy's matmul may use
fused multiply-adds (BLAS) and so differs from any loop in the last bit.
"""
import numpy as np

from fpirhc.method._compile import as_c
from fpirhc.method.horizon import HorizonProblem, difference_stencils
from fpirhc.method.plant import open_loop
from fpirhc.method.tracking import AdaptiveTracker


def _shifted(F, s):
    K = F.shape[1]
    return F[:, np.minimum(np.arange(K) + s, K - 1)]


def run_reference(loop, T, nominal, z0=None):
    """(records dict (S, D) arrays and 'Z' (S, n, D), horizon rows, diverged) of ``loop`` (a ClosedLoop)."""
    n, D, N, dt, r = loop.model.order, loop.model.dof, loop.N, loop.dt, loop.ratio
    K, step = N - n, loop.replan_every
    S = int(round(T / dt))  # every plant step of T: the last horizon applied for what is left of T
    n_h = -(-S // step)
    qN = as_c(nominal[:, 0, :])
    z = as_c(np.array(nominal[0] if z0 is None else z0, float))
    rec = {k: np.full((S, D), np.nan) for k in
           ("r", "r_des", "r_def", "r_est", "q_track", "q_opt", "q_est", "F", "F_opt", "lam")}
    Zrec = np.full((S, n, D), np.nan)
    hrows = []
    tracker = AdaptiveTracker(loop.model, dt, loop.tracking)
    target, direct = loop.tracking.target, loop.tracking.mode == "direct"
    held = np.arange(step) // r
    on_grid = np.flatnonzero(held * r == np.arange(step))
    grid_points = held[on_grid]
    nan_DK = np.full((D, K), np.nan)
    k, diverged = 0, False
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        S_dt = difference_stencils(n, dt)
        warm = loop.optimizer.settings.warm_start == "shift"
        prev = None
        for h in range(n_h):
            k0 = h * step
            made = min(step, S - k0)  # the steps this horizon applies
            start = z
            if loop.chain != "plant" and prev is not None:
                pts = prev[1][step:step + n] if loop.chain == "estimated" else prev[0][step:step + n]
                start = np.zeros((n, D))
                for m in range(n):
                    for j in range(D):
                        acc = 0.0
                        for s in range(n):
                            acc += S_dt[m, s] * pts[s, j]
                        start[m, j] = acc
            hp = HorizonProblem(loop.model, start, qN[k0:k0 + (N - 1) * r + 1:r], dt * r, loop.costs, loop.constraint)
            fine = hp if r == 1 else HorizonProblem(loop.model, start, qN[k0:k0 + loop.span + n], dt, loop.costs,
                                                    loop.constraint)
            sol = None
            if target == "nominal":
                track = qN[k0:k0 + loop.span + n]
                F_opt = lam = nan_DK
                q_opt = q_est = np.full((N, D), np.nan)
            else:
                x0 = None
                if warm and prev is not None:
                    q0, _, _ = hp.split(hp.initial_guess())
                    x0 = hp.join(q0, _shifted(prev[2], step // r), _shifted(prev[3], step // r))
                sol = loop.optimizer.solve(hp, x0)
                _, F_opt, lam = hp.split(sol.x)
                q_opt = hp.points(sol.x)
                q_est = fine.estimate(F_opt if r == 1 else np.repeat(F_opt, r, axis=1))
                track = {"optimized": q_opt, "estimated": q_est}.get(target)
                if target == "predicted":
                    track = q_opt.copy()
                    track[n:] -= hp.residuals(sol.x).T / (hp.S[n, n] * hp.weights)
                prev = (q_opt, q_est, F_opt, lam)
            diffs = fine.differences(track)[:made]
            refs = qN[k0:k0 + made] if loop.tracking.integral_ref == "nominal" else diffs[:, 0]
            hrows.append(dict(
                grad_before=sol.grad_before if sol else np.nan, grad_after=sol.grad_after if sol else np.nan,
                iterations=sol.iterations if sol else 0, residual_norm=sol.residual_norm if sol else np.nan,
                cost=sol.cost if sol else np.nan, opt_status=sol.status.value if sol else "skipped",
                grad_evals=sol.grad_evals if sol else 0,
                F_opt=np.asarray(F_opt, float).ravel().copy(), lambda_opt=np.asarray(lam, float).ravel().copy(),
                eigenvalues=(sol.eigenvalues.copy() if sol is not None and sol.eigenvalues is not None
                             else np.zeros(0))))
            rows = slice(k0, k0 + made)
            rec["r_est"][rows], rec["q_track"][rows] = diffs[:, n], track[:made]
            if target != "nominal":
                rec["q_est"][rows] = q_est[:made]
            mine = on_grid < made
            rec["q_opt"][k0 + on_grid[mine]] = q_opt[grid_points[mine]]
            rec["F_opt"][rows], rec["lam"][rows] = F_opt.T[held[:made]], lam.T[held[:made]]
            if direct:
                done, diverged = open_loop(loop.exact.function, loop.exact.p, z, as_c(F_opt.T[held[:made]]), dt,
                                           loop.bound, Zrec[rows], rec["r"][rows], rec["F"][rows])
            else:
                done, diverged = tracker.run(loop.exact, z, as_c(diffs), as_c(refs), k0, loop.bound, Zrec[rows],
                                             rec["r"][rows], rec["r_des"][rows], rec["r_def"][rows],
                                             rec["F"][rows])
            k = k0 + done - 1
            if diverged:
                break
    rec["Z"] = Zrec
    return {key: a[:k + 1] for key, a in rec.items()}, hrows, diverged

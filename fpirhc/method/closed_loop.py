"""The receding-horizon loop (docs/DESIGN.md, section 1): horizons solved, their trajectories tracked, a Result.

Horizon h starts at the plant's state at t_h. After optimising it, the plant (the exact model, explicit
Euler) runs K = N - n steps under the tracking controller, which tracks points 1..K+n of the horizon's
trajectory, so the last n points of one horizon are the first n of the next and t advances K dt.
:func:`fpirhc.runs.simulate.build` makes the objects this module needs from a configuration.
"""
from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np
import pandas as pd

from .costs import HorizonCosts
from ._compile import as_c
from .horizon import ConstraintSettings, HorizonProblem, difference_stencils
from .optimizer import HorizonOptimizer, OptimizerSettings
from .plant import free_motion, open_loop
from .result import Result, Status
from .settings import CHAINS, constraint_conflict
from .tracking import AdaptiveTracker, TrackingSettings

__all__ = ["ClosedLoop", "free_run"]

ProgressFn = Callable[[int, int], None]


def _step_table(t, horizon, Z, per_dof: dict) -> pd.DataFrame:
    """The steps table: t, horizon, the state columns q{j}, d{m}q{j} from Z (S, n, D), then ``{key}{j}``
    for each (S, D) array of ``per_dof`` in its order."""
    cols = {"t": t, "horizon": horizon}
    S, n, D = Z.shape
    for m in range(n):
        for j in range(D):
            cols[f"q{j + 1}" if m == 0 else f"d{m}q{j + 1}"] = Z[:, m, j]
    for key, arr in per_dof.items():
        for j in range(D):
            cols[f"{key}{j + 1}"] = arr[:, j]
    return pd.DataFrame(cols)


class ClosedLoop:
    """The FPI-based adaptive RHC loop.

    Parameters
    ----------
    exact : Plant, the controlled system.
    model : Plant, the approximate model (constraints and force computation).
    costs : HorizonCosts
    optimizer : OptimizerSettings
    tracking : TrackingSettings
    horizon : int, grid points N per horizon.
    dt : float, time step of the plant, the tracker and the nominal.
    bound : float, |q| or |q'| beyond this stops the run as ``diverged``.
    horizon_dt : float, spacing of the horizon's grid, a whole multiple r of dt (None or 0: dt, the paper's).
    replan_every : int, plant steps between horizons (None or 0: the horizon's span K r, the paper's pattern).
    chain : str, where a horizon's first n points come from: 'plant' (the plant's measured state), or the previous
        horizon's 'estimated' (qRealEst) or 'optimized' (qOpt) trajectory at the new start (the paper: "The last
        two points of a given horizon were used as the first two initial points of the next horizon").
    constraint : ConstraintSettings, the constraint's velocity difference and scale.

    On a coarse grid (r > 1) the constraints, costs and nominal live on the horizon's grid; the trajectory
    tracked at plant steps is the model's rollout at dt under the horizon's forces, each held for r plant
    steps (zero-order hold), and ``tracking.mode=direct`` applies those held forces to the plant.
    """

    def __init__(self, exact, model, costs: HorizonCosts, optimizer: OptimizerSettings, tracking: TrackingSettings,
                 horizon: int = 6, dt: float = 1e-3, bound: float = 1e3, horizon_dt: Optional[float] = None,
                 replan_every: Optional[int] = None, chain: str = "plant",
                 constraint: ConstraintSettings = ConstraintSettings()):
        if exact.order != model.order or exact.dof != model.dof:
            raise ValueError("exact plant and model must have the same order and DoF")
        if horizon < model.order + 2:
            raise ValueError(f"horizon={horizon} too short; needs >= {model.order + 2}")
        self.exact, self.model, self.costs = exact, model, costs
        self.optimizer = HorizonOptimizer(optimizer)
        self.tracking = tracking
        self.N, self.dt, self.bound = int(horizon), float(dt), float(bound)
        ratio = 1.0 if not horizon_dt else float(horizon_dt) / self.dt
        self.ratio = int(round(ratio))
        if self.ratio < 1 or abs(ratio - self.ratio) > 1e-9 * ratio:
            raise ValueError(f"horizon_dt={horizon_dt} is not a whole multiple of dt={dt}")
        self.span = (self.N - model.order) * self.ratio
        """Plant steps one horizon covers: K horizon steps of r plant steps."""
        self.replan_every = int(replan_every) if replan_every else self.span
        if not 1 <= self.replan_every <= self.span:
            raise ValueError(f"replan_every={replan_every} outside 1..{self.span} (the horizon's span in plant steps)")
        if self.ratio > 1 and tracking.target == "optimized":
            raise ValueError("tracking.target=optimized needs horizon_dt = dt: qOpt lives on the horizon's grid")
        if tracking.mode == "direct" and tracking.target == "nominal":
            raise ValueError("tracking.mode=direct applies the optimised forces: needs an optimised target")
        if chain not in CHAINS:
            raise ValueError(f"chain={chain!r} unknown; allowed: {', '.join(CHAINS)}")
        if self.ratio > 1 and (tracking.target == "predicted" or chain == "optimized"):
            raise ValueError("tracking.target=predicted and chain=optimized need horizon_dt = dt (qOpt's grid)")
        if optimizer.warm_start == "shift" and self.replan_every % self.ratio:
            raise ValueError("optimizer.warm_start=shift needs replan_every to be whole horizon steps")
        self.chain = chain
        if constraint.velocity != "forward" and model.order != 2:
            raise ValueError(f"constraint.velocity={constraint.velocity} needs a second-order model (order {model.order})")
        if constraint_conflict(optimizer, constraint):
            raise ValueError(constraint_conflict(optimizer, constraint))
        self.constraint = constraint

    def nominal_steps(self, T: float) -> int:
        """How many nominal states :meth:`run` needs for ``T`` seconds."""
        n_h = int(round(T / self.dt)) // self.replan_every
        return (n_h - 1) * self.replan_every + max((self.N - 1) * self.ratio + 1, self.span + self.model.order) + 1

    def run(self, T: float, nominal: np.ndarray, z0=None, progress: Optional[ProgressFn] = None,
            config=None) -> Result:
        """Simulate ``T`` seconds tracking ``nominal`` (states (S, n, D) at dt, S >= :meth:`nominal_steps`)."""
        t_wall = time.perf_counter()
        n, D, N, dt, r = self.model.order, self.model.dof, self.N, self.dt, self.ratio
        K, step = N - n, self.replan_every
        n_h = int(round(T / dt)) // step
        if nominal.shape[0] < self.nominal_steps(T):
            raise ValueError(f"nominal has {nominal.shape[0]} points; needs {self.nominal_steps(T)}")
        qN = as_c(nominal[:, 0, :])
        z = as_c(np.array(nominal[0] if z0 is None else z0, float))  # advanced in place by the tracker
        S = n_h * step
        rec = {k: np.full((S, D), np.nan) for k in
               ("r", "r_des", "r_def", "r_est", "q_track", "q_opt", "q_est", "F", "F_opt", "lam")}
        Zrec = np.full((S, n, D), np.nan)
        hrows = []
        tracker = AdaptiveTracker(self.model, dt, self.tracking)
        target, direct = self.tracking.target, self.tracking.mode == "direct"
        held = np.arange(step) // r  # the horizon step each plant step of a horizon falls in
        on_grid = np.flatnonzero(held * r == np.arange(step))  # plant steps that are points of the horizon's grid
        grid_points = held[on_grid]
        status, message, k = Status.OK, "", 0
        nan_DK = np.full((D, K), np.nan)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            S_dt = difference_stencils(n, dt)
            warm = self.optimizer.settings.warm_start == "shift"
            prev = None  # the previous horizon's (q_opt, q_est, F_opt, lam)
            for h in range(n_h):
                k0 = h * step
                start = z  # the horizon's state: the plant's, or the previous plan's at this time (chain)
                if self.chain != "plant" and prev is not None:
                    pts = prev[1][step:step + n] if self.chain == "estimated" else prev[0][step:step + n]
                    start = as_c(S_dt[:n, :n] @ pts)
                hp = HorizonProblem(self.model, start, qN[k0:k0 + (N - 1) * r + 1:r], dt * r, self.costs, self.constraint)
                # the same start on the plant's grid: where the trajectory tracked at plant steps lives
                fine = hp if r == 1 else HorizonProblem(self.model, start, qN[k0:k0 + self.span + n], dt, self.costs,
                                                        self.constraint)
                sol = None
                if target == "nominal":
                    track = qN[k0:k0 + self.span + n]
                    F_opt = lam = nan_DK
                    q_opt = q_est = np.full((N, D), np.nan)
                else:
                    x0 = None
                    if warm and prev is not None:
                        q0, _, _ = hp.split(hp.initial_guess())
                        x0 = hp.join(q0, _shifted(prev[2], step // r), _shifted(prev[3], step // r))
                    sol = self.optimizer.solve(hp, x0)
                    _, F_opt, lam = hp.split(sol.x)
                    q_opt = hp.points(sol.x)
                    q_est = fine.estimate(F_opt if r == 1 else np.repeat(F_opt, r, axis=1))  # zero-order hold at dt
                    track = {"optimized": q_opt, "estimated": q_est}.get(target)
                    if target == "predicted":  # q(i+n) from the model's step at the qOpt points i..i+n-1
                        track = q_opt.copy()
                        track[n:] -= hp.residuals(sol.x).T / (hp.S[n, n] * hp.weights)
                    prev = (q_opt, q_est, F_opt, lam)
                diffs = fine.differences(track)[:step]  # (step, n+1, D) at dt
                refs = qN[k0:k0 + step] if self.tracking.integral_ref == "nominal" else diffs[:, 0]
                hrows.append(dict(
                    horizon=h, t=k0 * dt,
                    grad_before=sol.grad_before if sol else np.nan, grad_after=sol.grad_after if sol else np.nan,
                    iterations=sol.iterations if sol else 0, residual_norm=sol.residual_norm if sol else np.nan,
                    cost=sol.cost if sol else np.nan, opt_status=sol.status.value if sol else "skipped",
                    grad_evals=sol.grad_evals if sol else 0,
                    F_opt=np.asarray(F_opt, float).ravel().copy(), lambda_opt=np.asarray(lam, float).ravel().copy(),
                    eigenvalues=(sol.eigenvalues.copy() if sol is not None and sol.eigenvalues is not None
                                 else np.zeros(0))))
                # what the horizon fixes for its steps, recorded in bulk (rows past a divergence are cut below)
                rows = slice(k0, k0 + step)
                rec["r_est"][rows], rec["q_track"][rows], rec["q_est"][rows] = diffs[:, n], track[:step], q_est[:step]
                rec["q_opt"][k0 + on_grid] = q_opt[grid_points]
                rec["F_opt"][rows], rec["lam"][rows] = F_opt.T[held], lam.T[held]
                if direct:  # classical RHC: the optimal forces, held for r plant steps, go to the plant
                    done, diverged = open_loop(self.exact.function, self.exact.p, z, as_c(F_opt.T[held]), dt,
                                               self.bound, Zrec[rows], rec["r"][rows], rec["F"][rows])
                else:
                    done, diverged = tracker.run(self.exact, z, as_c(diffs), as_c(refs), k0, self.bound, Zrec[rows],
                                                 rec["r"][rows], rec["r_des"][rows], rec["r_def"][rows],
                                                 rec["F"][rows])
                k = k0 + done - 1
                if diverged:
                    status = Status.DIVERGED
                    message = f"state left the bound {self.bound:g} at t={(k + 1) * dt:.3f}s (horizon {h})"
                    break
                if progress is not None:
                    progress(h + 1, n_h)
        n_rec = (k + 1) if S else 0
        steps = _step_table(np.arange(n_rec) * dt, np.arange(n_rec) // step, Zrec[:n_rec],
                            {"qN": qN[:n_rec], **{key: arr[:n_rec] for key, arr in rec.items()}})
        return Result(steps, pd.DataFrame(hrows, columns=_HORIZON_COLUMNS), status, message,
                      time.perf_counter() - t_wall, D, dt, config)


def _shifted(F, s):
    """F (D, K) shifted left by s horizon steps, the last column repeated."""
    K = F.shape[1]
    return F[:, np.minimum(np.arange(K) + s, K - 1)]


_HORIZON_COLUMNS = ["horizon", "t", "grad_before", "grad_after", "iterations", "residual_norm", "cost",
                    "opt_status", "grad_evals", "F_opt", "lambda_opt", "eigenvalues"]


def free_run(exact, T: float, dt: float, z0=None, config=None) -> Result:
    """Free motion (F = 0) as a Result: the nominal is the motion itself (paper Figs. 2-3)."""
    t_wall = time.perf_counter()
    t, Z, R = free_motion(exact, T, dt, z0)
    steps = _step_table(t, np.zeros(t.size, int), Z, {"qN": Z[:, 0], "r": R, "F": np.zeros_like(R)})
    return Result(steps, pd.DataFrame(columns=_HORIZON_COLUMNS), Status.OK, "",
                  time.perf_counter() - t_wall, exact.dof, dt, config)

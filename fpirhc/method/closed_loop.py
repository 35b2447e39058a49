"""The receding-horizon loop (docs/DESIGN.md, section 1): horizons solved, their trajectories tracked, a Result.

Horizon h starts at the plant's state at t_h. After optimising it, the plant (the exact model, explicit
Euler) runs K = N - n steps under the tracking controller, which tracks points 1..K+n of the horizon's
trajectory, so the last n points of one horizon are the first n of the next and t advances K dt.
:func:`fpirhc.runs.simulate.build` makes the objects this module needs from a configuration.

The loop itself is compiled (:mod:`fpirhc.method._loop_kernels`): :meth:`ClosedLoop.run` packs the settings into
codes once, allocates the records and calls it for chunks of horizons (all at once without a progress callback),
then turns the records into a :class:`~fpirhc.method.result.Result`. Only ``optimizer.rule=ipopt`` solves in
Python, between the same compiled first and last steps of each horizon.
"""
from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np
import pandas as pd

from . import _loop_kernels as lk
from ._compile import Kernel, as_c
from ._solver_kernels import RULE_CODES
from .costs import HorizonCosts
from .horizon import ConstraintSettings, HorizonProblem, constraint_extras, difference_stencils, fixed_matrix
from .optimizer import HorizonOptimizer, OptimizerSettings
from .plant import free_motion
from .result import Result, Status
from .settings import CHAINS, constraint_conflict
from .tracking import AdaptiveTracker, TrackingSettings

__all__ = ["ClosedLoop", "free_run"]

ProgressFn = Callable[[int, int], None]


def _step_table(t, horizon, Z, per_dof: dict) -> dict:
    """The steps table's columns: t, horizon, the state columns q{j}, d{m}q{j} from Z (S, n, D), then
    ``{key}{j}`` for each (S, D) array of ``per_dof`` in its order (contiguous copies)."""
    cols = {"t": t, "horizon": horizon}
    S, n, D = Z.shape
    for m in range(n):
        for j in range(D):
            cols[f"q{j + 1}" if m == 0 else f"d{m}q{j + 1}"] = np.ascontiguousarray(Z[:, m, j])
    for key, arr in per_dof.items():
        for j in range(D):
            cols[f"{key}{j + 1}"] = np.ascontiguousarray(arr[:, j])
    return cols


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
        n_h = -(-int(round(T / self.dt)) // self.replan_every)
        return (n_h - 1) * self.replan_every + max((self.N - 1) * self.ratio + 1, self.span + self.model.order) + 1

    def run(self, T: float, nominal: np.ndarray, z0=None, progress: Optional[ProgressFn] = None,
            config=None) -> Result:
        """Simulate ``T`` seconds tracking ``nominal`` (states (S, n, D) at dt, S >= :meth:`nominal_steps`)."""
        t_wall = time.perf_counter()
        n, D, N, dt = self.model.order, self.model.dof, self.N, self.dt
        K, step, span = N - n, self.replan_every, self.span
        S = int(round(T / dt))  # plant steps: the last horizon is planned whole and applied for what is left of T
        n_h = -(-S // step)
        if nominal.shape[0] < self.nominal_steps(T):
            raise ValueError(f"nominal has {nominal.shape[0]} points; needs {self.nominal_steps(T)}")
        qN = as_c(nominal[:, 0, :])
        z = as_c(np.array(nominal[0] if z0 is None else z0, float))  # advanced in place by the tracker
        rec = tuple(np.full((S, D), np.nan) for _ in _STEP_RECORDS)
        Zrec = np.full((S, n, D), np.nan)
        hrec = (np.full((n_h, lk.N_STATS), np.nan), np.full((n_h, D * K), np.nan), np.full((n_h, D * K), np.nan),
                np.zeros((n_h, 3 * D * K)), np.zeros(n_h, np.int64))
        prev = (np.full((N, D), np.nan), np.full((span + n, D), np.nan), np.zeros(D * K), np.zeros(D * K), np.zeros(1))
        tracker = AdaptiveTracker(self.model, dt, self.tracking)
        tr = (tracker.constants, *tracker.gains, tracker.state, float(self.bound))
        plants = (self.model.function, self.model.p, self.exact.function, self.exact.p, self.model.second)
        consts, band = self._consts()
        plan, solver = self._plan(step), self.optimizer.kernel_settings(D, K, band)
        status, message, h, k = Status.OK, "", 0, -1
        external = plan[lk.PLAN_FIELDS.index("rule")] == lk.RULE_EXTERNAL
        chunk = n_h if progress is None else max(1, min(n_h, _PROGRESS_CHUNK))
        diverged = False
        t_loop = 0.0
        while h < n_h and not diverged:
            t_in = time.perf_counter()
            if external:
                h, k, diverged = self._external_horizon(plants, consts, plan, tr, qN, z, prev, rec, Zrec, hrec, h)
            else:
                h, k, diverged = _run_horizons(plants, consts, plan, solver, tr, qN, z, prev, rec, Zrec, hrec, h,
                                               min(n_h, h + chunk))
            t_loop += time.perf_counter() - t_in
            if diverged:
                status = Status.DIVERGED
                message = f"state left the bound {self.bound:g} at t={(k + 1) * dt:.3f}s (horizon {h - 1})"
            elif progress is not None:
                progress(h, n_h)
        n_rec = (k + 1) if S else 0
        steps = _step_table(np.arange(n_rec) * dt, np.arange(n_rec) // step, Zrec[:n_rec],
                            {"qN": qN[:n_rec], **{key: arr[:n_rec] for key, arr in zip(_STEP_RECORDS, rec)}})
        res = Result(steps, _horizon_table(hrec, h, step, dt), status, message, time.perf_counter() - t_wall, D, dt,
                     config, _HORIZON_COLUMNS)
        res.loop_time = t_loop
        return res

    def _plan(self, step: int) -> np.ndarray:
        """The loop's int64 codes in the order of :data:`fpirhc.method._loop_kernels.PLAN_FIELDS`."""
        rule = self.optimizer.settings.rule
        code = (lk.RULE_NONE if self.tracking.target == "nominal" else lk.RULE_SHOOTING if rule == "shooting"
                else lk.RULE_EXTERNAL if rule == "ipopt" else RULE_CODES[rule])
        values = dict(chain=lk.CHAIN_CODES[self.chain], target=lk.TARGET_CODES[self.tracking.target],
                      direct=self.tracking.mode == "direct", integral_nominal=self.tracking.integral_ref == "nominal",
                      warm=self.optimizer.settings.warm_start == "shift", r=self.ratio, step=step, N=self.N, rule=code)
        return np.array([int(values[f]) for f in lk.PLAN_FIELDS], np.int64)

    def _consts(self) -> tuple[tuple, int]:
        """((S_c, Fm_c, E_c, S_f, Fm_f, E_f, S_dt, cm), band): the horizon's grid and the plant's (see
        :mod:`fpirhc.method._loop_kernels`), and the Jacobian's band on the horizon's grid."""
        out, bands = [], []
        for hdt in (self.dt * self.ratio, self.dt):
            S, E, band = constraint_extras(self.model, self.constraint, hdt)
            out += [S, fixed_matrix(self.model.order, hdt), E]
            bands.append(band)
        out += [difference_stencils(self.model.order, self.dt), self.costs.matrix]
        return tuple(np.array(a, dtype=np.float64, order="C") for a in out), bands[0]  # writable copies: one type

    def _external_horizon(self, plants, consts, plan, tr, qN, z, prev, rec, Zrec, hrec, h):
        """One horizon solved by IPOPT (not compiled) between the loop's compiled first and last steps."""
        n, D, N, r = self.model.order, self.model.dof, self.N, self.ratio
        start, nom, x0 = np.empty((n, D)), np.empty((N, D)), np.empty(3 * D * (N - n))
        _begin(plan, consts, qN, z, prev, h, start, nom, x0)
        hp = HorizonProblem(self.model, start, nom, self.dt * r, self.costs, self.constraint)
        sol = self.optimizer.solve(hp, x0)
        eig = np.zeros(0) if sol.eigenvalues is None else as_c(sol.eigenvalues)
        stats = np.array([sol.grad_before, sol.grad_after, sol.iterations, sol.residual_norm, sol.cost,
                          _STATUS_CODES[sol.status.value], sol.grad_evals], float)
        made, diverged = _end(plants, consts, plan, tr, qN, z, prev, rec, Zrec, hrec, h, start, nom, as_c(sol.x),
                              stats, eig, int(eig.size))
        return h + 1, h * self.replan_every + made - 1, bool(diverged)


def _horizon_table(hrec, n_rec: int, step: int, dt: float) -> dict:
    """The horizons table's columns from the compiled loop's records (the first ``n_rec`` horizons)."""
    stats, F, lam, eig, neig = (a[:n_rec] for a in hrec)
    cols = dict(horizon=np.arange(n_rec), t=np.arange(n_rec) * step * dt, grad_before=stats[:, 0],
                grad_after=stats[:, 1], iterations=stats[:, 2].astype(np.int64), residual_norm=stats[:, 3],
                cost=stats[:, 4],
                opt_status=np.array([lk.STATUS_NAMES[int(c)] for c in stats[:, 5]], dtype=object),
                grad_evals=stats[:, 6].astype(np.int64), F_opt=F.copy(), lambda_opt=lam.copy(),
                eigenvalues=[eig[i, :neig[i]].copy() for i in range(n_rec)])
    return {k: cols[k] for k in _HORIZON_COLUMNS}


_STEP_RECORDS = ("r", "r_des", "r_def", "r_est", "q_track", "q_opt", "q_est", "F", "F_opt", "lam")
"""The per-step records of the loop, in the order the compiled loop takes them."""
_STATUS_CODES = {name: code for code, name in lk.STATUS_NAMES.items()}
_PROGRESS_CHUNK = 25
"""Horizons per compiled call when progress is reported (one report per call)."""
_run_horizons, _begin, _end = Kernel(lk.run_horizons), Kernel(lk.horizon_begin), Kernel(lk.horizon_end)


_HORIZON_COLUMNS = ["horizon", "t", "grad_before", "grad_after", "iterations", "residual_norm", "cost",
                    "opt_status", "grad_evals", "F_opt", "lambda_opt", "eigenvalues"]


def free_run(exact, T: float, dt: float, z0=None, config=None) -> Result:
    """Free motion (F = 0) as a Result: the nominal is the motion itself (paper Figs. 2-3)."""
    t_wall = time.perf_counter()
    t, Z, R = free_motion(exact, T, dt, z0)
    steps = _step_table(t, np.zeros(t.size, int), Z, {"qN": Z[:, 0], "r": R, "F": np.zeros_like(R)})
    return Result(steps, pd.DataFrame(columns=_HORIZON_COLUMNS), Status.OK, "",
                  time.perf_counter() - t_wall, exact.dof, dt, config)

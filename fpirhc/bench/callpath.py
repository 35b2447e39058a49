"""The Python call path of one horizon solve (issue 26): what building the problem and calling the compiled solver
from Python adds to the kernel, for a user who solves horizons in a loop of their own.

Measured on the captured horizons, in one run: each path timed in alternation with the kernel (41 pairs of
~10 ms blocks), the overhead the median of the paired differences (then the median over the horizons):

- ``kernel``: the compiled shooting solver called through its entry point with every argument prepared;
- ``thin``: :meth:`fpirhc.method.optimizer.HorizonSolver.solve` (the state and nominal written into the problem in
  place, the same kernel call): ``horizon_call_overhead_us`` = thin - kernel;
- ``solve_horizon``: a new :class:`HorizonProblem` and :func:`solve_horizon`, the general path, for comparison;
- one Newton step (the SQP_RTI-like real-time iteration): :meth:`HorizonSolver.step` against the kernel called
  with one iteration (``step_overhead_us``).

On a loaded machine the paired difference of two ~0.2 ms calls swings by tens of microseconds (cache and
scheduling), so the path is also timed by itself: :meth:`HorizonSolver.solve` with the compiled solver replaced,
for the measurement only, by a function returning its last result (``direct_overhead_us``: the reset of the
problem, the start point, the call and the result record; the kernel's own entry, which the bare kernel call pays
as well, is not in it). ``horizon_call_overhead_us`` is that direct time; the paired difference is reported beside it.
"""
from __future__ import annotations

import time
from statistics import median

from ..method import optimizer as _opt
from ..method.horizon import HorizonProblem
from ..method.optimizer import SOLVER_SETTINGS, HorizonSolver, _optimizer, _solve_shooting, solve_horizon

from .common import _time_call

__all__ = ["bench_call_path", "TARGETS", "verdicts", "rows"]

TARGETS = {"horizon_call_overhead_us": "building a horizon and calling the compiled solve from Python adds <= 20 us "
                                       "at N = 6 (HorizonSolver.solve's path without the compiled solve)"}


def _kernel_args(hp):
    it, _, dx, exact_J, _, _, colour, pattern, ncol, _, _, record, tol, exact_H, hstep, constants = \
        _optimizer(SOLVER_SETTINGS).kernel_settings(hp.D, hp.K, hp.band)
    return it, (tol, exact_H, hstep, record, dx, exact_J, colour, pattern, ncol) + tuple(constants)


def _paired(a, b, pairs, min_time=0.01):
    """Median over ``pairs`` of (per-call time of b - per-call time of a), a and b timed in alternation, and the
    medians of each: on a loaded machine a difference of microseconds between calls of ~0.2 ms is seen only so."""
    a(), b()
    t0 = time.perf_counter()
    a()
    number = max(1, int(min_time / max(time.perf_counter() - t0, 1e-9)))
    ta, tb = [], []
    for _ in range(pairs):
        for fn, out in ((a, ta), (b, tb)):
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            out.append((time.perf_counter() - t0) / number)
    return median(y - x for x, y in zip(ta, tb)), median(ta), median(tb)


def bench_call_path(problems, repeats, pairs=None) -> dict:
    """The call path's timings on the captured problems of one N (see the module docstring); ``pairs`` default 41
    (11 with one repeat: --quick)."""
    pairs = pairs or (41 if repeats > 1 else 11)
    rows = []
    for hp in problems:
        hs = HorizonSolver(hp.plant, hp.costs, hp.N, hp.dt)
        it, tail = _kernel_args(hp)
        start = hp.initial_guess()
        sol = hs.solve(hp.z0, hp.nominal)
        x_star = sol.x.copy()
        kernel = lambda: _solve_shooting(hp.H, hp.plant.second, start, it, *tail)  # noqa: E731
        d, k, t = _paired(kernel, lambda: hs.solve(hp.z0, hp.nominal), pairs)
        dg, _, g = _paired(kernel, lambda: solve_horizon(HorizonProblem(hp.plant, hp.z0, hp.nominal, hp.dt, hp.costs),
                                                         SOLVER_SETTINGS), pairs)
        d1, k1, t1 = _paired(lambda: _solve_shooting(hp.H, hp.plant.second, start, 1, *tail),
                             lambda: hs.step(hp.z0, hp.nominal, start), pairs)
        last = _solve_shooting(hp.H, hp.plant.second, start, it, *tail)
        try:
            _opt._solve_shooting = lambda *args: last  # noqa: E731 - the path without the compiled solve
            direct = _time_call(lambda: hs.solve(hp.z0, hp.nominal), max(repeats, 5), min_time=0.02)
            direct_step = _time_call(lambda: hs.step(hp.z0, hp.nominal, start), max(repeats, 5), min_time=0.02)
        finally:
            _opt._solve_shooting = _solve_shooting
        ref = solve_horizon(hp, SOLVER_SETTINGS)
        rows.append(dict(kernel=k, thin=t, solve_horizon=g, kernel_step=k1, thin_step=t1, overhead=d,
                         solve_horizon_overhead=dg, step_overhead=d1, direct=direct, direct_step=direct_step,
                         iterations=sol.iterations,
                         same_as_solve_horizon=bool((ref.x == x_star).all()), grad_after=sol.grad_after))
    med = {key: median(r[key] for r in rows) for key in ("kernel", "thin", "solve_horizon", "kernel_step", "thin_step",
                                                          "overhead", "solve_horizon_overhead", "step_overhead",
                                                          "direct", "direct_step")}
    return dict(N=problems[0].N, **med, overhead_us=1e6 * med["overhead"], direct_overhead_us=1e6 * med["direct"],
                direct_step_overhead_us=1e6 * med["direct_step"],
                solve_horizon_overhead_us=1e6 * med["solve_horizon_overhead"],
                step_overhead_us=1e6 * med["step_overhead"], pairs=pairs,
                same_as_solve_horizon=all(r["same_as_solve_horizon"] for r in rows), problems=rows)


def verdicts(out) -> dict:
    v = out.get("horizon_call_overhead_us")
    return {"horizon_call_overhead_us": None if v is None else bool(v <= 20.0)}


def rows(out) -> list:
    cp = out.get("call_path") or {}
    if not cp:
        return []
    body = [[N, f"{e['kernel'] * 1e6:.1f} us", f"{e['thin'] * 1e6:.1f} us",
             f"{e['direct_overhead_us']:.1f} us (paired {e['overhead_us']:.1f} us)",
             f"{e['solve_horizon'] * 1e6:.1f} us", f"{e['solve_horizon_overhead_us']:.1f} us",
             f"{e['kernel_step'] * 1e6:.1f} us", f"{e['thin_step'] * 1e6:.1f} us",
             f"{e['direct_step_overhead_us']:.1f} us (paired {e['step_overhead_us']:.1f} us)",
             "yes" if e["same_as_solve_horizon"] else "NO"] for N, e in cp.items()]
    return [("the Python call path of one horizon (shooting to 1e-08; medians; overhead: the path timed without the "
             "compiled solve, and the paired difference with the kernel)",
             ["N", "kernel", "HorizonSolver.solve", "overhead", "new problem + solve_horizon", "its overhead",
              "kernel 1 step", "HorizonSolver.step", "step overhead", "same x as solve_horizon"], body)]

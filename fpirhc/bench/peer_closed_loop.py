"""A closed loop with a peer's horizon solver (issue 26): fig9's plant, every K steps one warm-started horizon
solve from the plant's state, its K optimal forces applied to the exact plant (explicit Euler), as do-mpc's loop
(:func:`fpirhc.bench.dompc.dompc_closed_loop`) and as fpirhc's loop with ``tracking.mode=direct`` (its F_opt applied).
"""
from __future__ import annotations

import time
from statistics import median

import numpy as np

__all__ = ["fig9_loop_setup", "peer_closed_loop"]


def fig9_loop_setup(T, N, dt=1e-3):
    """(components, nominal states Znom, start state z (2, D)) of fig9 as :func:`fpirhc.simulate_config` starts it."""
    from ..method.plant import free_motion
    from ..runs.scenarios import scenario_config
    from ..runs.simulate import build

    cfg = scenario_config("fig9", horizon=N, T=T)
    comp = build(cfg)
    _, Znom, _ = free_motion(comp.exact, T + (N + 1) * dt, dt)
    z = Znom[0].copy()
    z[0] += np.asarray(cfg.q0_offset[:comp.model.dof], float)
    z[1] += np.asarray(cfg.qd0_offset[:comp.model.dof], float)
    return comp, Znom, z


def peer_closed_loop(make_solve, T, N, dt=1e-3):
    """``make_solve(comp, N, dt)`` returns ``solve(z (2, D), window (N, D), first) -> F (D, K)`` (with a list
    ``solve.iterations``, if it keeps one, of the solver's iterations per horizon); its build is not timed. Returns wall seconds per simulated second and the largest |q - qN| over the run."""
    from ..method.plant import euler_step

    comp, Znom, z = fig9_loop_setup(T, N, dt)
    t0 = time.perf_counter()
    solve = make_solve(comp, N, dt)
    build = time.perf_counter() - t0
    K = N - 2
    steps = int(round(T / dt)) // K
    err = 0.0
    euler_step(comp.exact, z.copy(), np.zeros(z.shape[1]), dt)  # its compiled code loaded before the clock starts
    t0 = time.perf_counter()
    for h in range(steps):
        k0 = h * K
        F = solve(z, Znom[k0:k0 + N, 0], h == 0)
        for s in range(K):
            z, _ = euler_step(comp.exact, z, F[:, s], dt)
            err = max(err, float(np.abs(z[0] - Znom[k0 + s + 1, 0]).max()))
    wall = time.perf_counter() - t0
    its = getattr(solve, "iterations", None)
    return dict(T=T, N=N, horizons=steps, wall=wall, wall_per_simulated_second=wall / T, max_tracking_error=err,
                build_time=build, iterations_median=median(its) if its else None)

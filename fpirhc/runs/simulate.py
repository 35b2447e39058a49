"""From a configuration to a result: ``build`` the method's objects, run them, return the Result.

Data flow: :class:`~fpirhc.runs.config.SimulationConfig` -> :func:`build` (plants, costs, settings) ->
:class:`~fpirhc.method.closed_loop.ClosedLoop` (or :func:`~fpirhc.method.closed_loop.free_run`) ->
:class:`~fpirhc.method.result.Result`. :func:`simulate` is the library's entry point (``fpirhc.simulate``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from ..method.closed_loop import ClosedLoop, ProgressFn, free_run
from ..method.costs import HorizonCosts
from ..method.optimizer import OptimizerSettings
from ..method.chains import chain_plants
from ..method.plant import VanDerPolChain, VanDerPolParams, approximate_params, free_motion
from ..method.result import Result
from ..method.tracking import TrackingSettings
from .config import SimulationConfig
from .plants import SIZED_PLANTS, plant_order
from .scenarios import DEFAULT_SCENARIO, scenario_config, validate

__all__ = ["Components", "build", "simulate_config", "simulate"]


@dataclass
class Components:
    """Everything a run needs, built from a config."""

    exact: object
    model: object
    costs: HorizonCosts
    optimizer: OptimizerSettings
    tracking: TrackingSettings
    config: SimulationConfig
    start: Optional[np.ndarray] = None
    """The nominal's initial state (n, D): rest at q = 0, or the blocks' origins of a sized chain."""


def _pattern(p, dof):
    """(exact parameters, factors) of the first ``dof`` entries of the plant lists."""
    exact = VanDerPolParams(m=tuple(p.m[:dof]), k=tuple(p.k[:dof]), L0=tuple(p.L0[:dof]), b=tuple(p.b[:dof]),
                            a=tuple(p.a[:dof]), sigma=p.sigma, k12=p.k12 if dof > 1 else 0.0, L12=p.L12)
    factors = dict(m=p.factor_m[:dof], k=p.factor_k[:dof], L0=p.factor_L0[:dof], b=p.factor_b[:dof],
                   a=p.factor_a[:dof], sigma=p.factor_sigma, k12=p.factor_k12, L12=p.factor_L12)
    return exact, factors


def _sized_plants(cfg: SimulationConfig):
    """(exact, model, start) of the chain of ``plant.dof`` by the rule of :mod:`fpirhc.method.chains`."""
    p = cfg.plant
    B = len(p.m)
    pattern, factors = _pattern(p, B)
    pattern = replace(pattern, k12=p.k12)  # a one-oscillator pattern still couples its chain (D = 1 drops it)
    return chain_plants(p.dof, plant_order(p.name), pattern, factors, tau=p.tau, factor_tau=p.factor_tau,
                        model_error=p.model_error)


def _plants(cfg: SimulationConfig):
    p = cfg.plant
    if p.name in SIZED_PLANTS:
        return _sized_plants(cfg)
    exact, factors = _pattern(p, 1 if p.name == "vdp" else len(p.m))
    approx = approximate_params(exact, factors) if p.model_error else exact
    return VanDerPolChain(exact), VanDerPolChain(approx), None


def build(cfg: SimulationConfig) -> Components:
    """Validate ``cfg`` and build the plants, costs and settings."""
    validate(cfg)
    exact, model, start = _plants(cfg)
    c = cfg.cost
    costs = HorizonCosts.from_params(c.A_c, c.alpha_c, c.A_t, c.alpha_t, c.A_f, c.alpha_f, c.B_u, c.M, c.tamed)
    return Components(exact, model, costs, cfg.optimizer, cfg.tracking, cfg, start)


def _offsets(values, D: int) -> np.ndarray:
    """``q0_offset`` / ``qd0_offset`` for D DoFs: their first D entries, repeated when shorter (the sized plants)."""
    v = np.asarray(values, float)
    return v[np.arange(D) % v.size]


def simulate_config(cfg: SimulationConfig, progress: Optional[ProgressFn] = None) -> Result:
    """Run one validated configuration."""
    c = build(cfg)
    D = c.exact.dof
    n = c.exact.order
    if cfg.controller == "none":
        return free_run(c.exact, cfg.T, cfg.dt, z0=c.start, config=cfg)
    loop = ClosedLoop(c.exact, c.model, c.costs, c.optimizer, c.tracking, cfg.horizon, cfg.dt, cfg.bound,
                      horizon_dt=cfg.horizon_dt, replan_every=cfg.replan_every, chain=cfg.chain,
                      constraint=cfg.constraint)
    # nominal: free motion of the exact model from rest, long enough for the last horizon
    _, Znom, _ = free_motion(c.exact, (loop.nominal_steps(cfg.T) + 1) * cfg.dt, cfg.dt, z0=c.start)
    z0 = Znom[0].copy()
    z0[0] += _offsets(cfg.q0_offset, D)
    if n > 1:
        z0[1] += _offsets(cfg.qd0_offset, D)
    return loop.run(cfg.T, Znom, z0, progress=progress, config=cfg)


def simulate(scenario: str = DEFAULT_SCENARIO, progress: Optional[ProgressFn] = None, **overrides) -> Result:
    """Run a paper scenario with overrides, e.g. ``simulate("fig9", horizon=10, T=1.0, **{"optimizer.rule": "lm"})``.

    Parameters
    ----------
    scenario : str
        A key of :data:`fpirhc.runs.scenarios.SCENARIOS` (default ``fig9``).
    progress : callable(done, total), optional
        Called after every horizon.
    **overrides
        Top-level keys (``horizon``, ``T``, ``dt``, ...), dotted group keys, or group dicts
        (``optimizer={"iterations": 5}``).

    Returns
    -------
    Result
    """
    return simulate_config(scenario_config(scenario, **overrides), progress=progress)

"""Configuration: one dataclass per group, the same classes for the library and for Hydra.

``SimulationConfig`` is the whole run; its groups ``plant``, ``cost``, ``optimizer`` and ``tracking``
mirror the ``conf/`` folders. :func:`validate` checks a config and raises :class:`ConfigError` with a
one-line message naming the key and what is allowed; :func:`apply_overrides` applies
``{"optimizer.iterations": 5}``-style overrides and rejects unknown keys. Every numeric key (int, float or
list of floats; :func:`numeric_keys`) must be finite: both functions reject nan, inf and -inf by the field's
type, before the settings classes are constructed, so a key added later is checked without new code.

This module knows nothing of Hydra: :mod:`fpirhc.runs.hydra` registers these classes as its schema.
"""
from __future__ import annotations

import dataclasses
import functools
import difflib
import math
from dataclasses import dataclass, field
from typing import List

from ..method.settings import CHAINS, ConstraintSettings, OptimizerSettings, TrackingSettings, constraint_conflict
from .plants import MAX_DOF, PLANTS, SIZED_PLANTS, plant_dof, plant_order

__all__ = ["ConfigError", "PlantConfig", "CostConfig", "OptimizerConfig", "TrackingConfig", "ConstraintConfig",
           "SimulationConfig", "PLANTS", "SIZED_PLANTS", "MAX_DOF", "CONTROLLERS", "LATER_KEYS", "plant_order",
           "plant_dof", "validate", "apply_overrides", "to_dict", "from_dict", "flatten", "numeric_keys"]

CONTROLLERS = ("rhc", "none")
"""'rhc': the FPI-based adaptive RHC; 'none': free motion (paper Figs. 2-3)."""


LATER_KEYS = {"horizon_dt": 0.0, "replan_every": 0, "tracking.mode": "track", "chain": "plant",
              "optimizer.warm_start": "none", "tracking.integral_ref": "track", "optimizer.block": "all",
              "optimizer.hessian": "exact", "constraint.scale": "acceleration", "constraint.velocity": "forward",
              "plant.dof": 0, "plant.tau": 0.05, "plant.factor_tau": 1.0}
"""Keys added to the schema after results were stored, with their default: a run id leaves such a key out
while it holds that value, so the ids of configs that do not set it stay those of the results stored before
(results made by other code are still recomputed: the store compares the code fingerprint too)."""


class ConfigError(ValueError):
    """A configuration value is not allowed; the message is one line naming the key."""


@dataclass
class PlantConfig:
    """The exact plant and its approximate model (Table 1)."""

    name: str = "coupled_vdp"
    """Plant: one of PLANTS."""
    dof: int = 0
    """Oscillators of the 'chain' and 'third_order' plants, 1..32 (the lists below are their pattern, repeated:
    :mod:`fpirhc.method.chains`); 0 for the other plants, whose size the lists give."""
    tau: float = 0.05
    """'third_order': the lag [s] of the chain's acceleration, tau q^(3) + q'' = a(q, q', F) (not in the paper)."""
    m: List[float] = field(default_factory=lambda: [1.0, 2.0])
    """Masses [kg] of the exact model."""
    k: List[float] = field(default_factory=lambda: [10.0, 15.0])
    """Spring constants [N/m]."""
    L0: List[float] = field(default_factory=lambda: [-5.0, 3.0])
    """Zero-force positions [m] (L10 = -5, see DESIGN.md 1)."""
    b: List[float] = field(default_factory=lambda: [1.2, 1.3])
    """Damping / excitation coefficients [N s/m]."""
    a: List[float] = field(default_factory=lambda: [0.4, 0.5])
    """Excitation / damping separators [m]."""
    sigma: float = 1.2
    """Coupling exponent."""
    k12: float = 16.0
    """Coupling stiffness of the exact model (0: decoupled)."""
    L12: float = 8.0
    """Coupling length [m] (not in Table 1; L20 - L10)."""
    model_error: bool = True
    """Approximate model = exact times the factors below (True) or = exact (False)."""
    factor_m: List[float] = field(default_factory=lambda: [0.5, 1.2])
    """Approximate / exact mass ratios (Table 1)."""
    factor_k: List[float] = field(default_factory=lambda: [1.2, 0.8])
    factor_L0: List[float] = field(default_factory=lambda: [1.3, 0.9])
    factor_b: List[float] = field(default_factory=lambda: [1.2, 1.2])
    factor_a: List[float] = field(default_factory=lambda: [0.5, 1.2])
    factor_sigma: float = 1.2
    factor_k12: float = 1.1
    factor_L12: float = 1.0
    """L12 is not in Table 1: kept exact by default."""
    factor_tau: float = 1.0
    """'third_order': approximate / exact tau (not in Table 1: exact by default)."""


@dataclass
class CostConfig:
    """The horizon costs C, T, P in the paper's symbols."""

    A_c: float = 1e-3
    """Tracking-cost scale A_C [m] at the inner points."""
    alpha_c: float = 8.0
    """Tracking-cost exponent alpha_C."""
    A_t: float = 1e-3
    """Terminal-cost scale A_T [m]."""
    alpha_t: float = 8.0
    """Terminal-cost exponent alpha_T."""
    A_f: float = 1e2
    """Force-penalty scale A_F [N]."""
    alpha_f: float = 6.0
    """Force-penalty exponent alpha_F."""
    B_u: float = 1e4
    """Force-penalty weight B_u (0 switches it off)."""
    M: float = 0.1
    """Taming parameter M inside the log."""
    tamed: bool = True
    """False: the bare power law |e/A|^alpha."""


OptimizerConfig = OptimizerSettings
"""The ``optimizer`` group: :class:`fpirhc.method.optimizer.OptimizerSettings` itself (one definition, validated on construction)."""

TrackingConfig = TrackingSettings
"""The ``tracking`` group: :class:`fpirhc.method.tracking.TrackingSettings` itself (one definition, validated on construction)."""

ConstraintConfig = ConstraintSettings
"""The ``constraint`` group: :class:`fpirhc.method.horizon.ConstraintSettings` itself (one definition, validated on construction)."""


@dataclass
class SimulationConfig:
    """One run. Defaults are the fig9/10 scenario."""

    scenario: str = "fig9"
    """Name of the preset this config came from (informational)."""
    controller: str = "rhc"
    """rhc | none (free motion)."""
    horizon: int = 6
    """Grid points per horizon N (>= order + 2, i.e. >= 4)."""
    horizon_dt: float = 0.0
    """Spacing of the horizon's grid [s]: a whole multiple of dt; 0 = dt (the paper's grid: the horizon spans
    (N - 1) dt = 5 ms at N = 6). The plant and the tracker keep running at dt."""
    replan_every: int = 0
    """Plant steps between two horizons; 0 = the horizon's span K horizon_dt / dt (the paper's pattern: the
    last points of a horizon are the first of the next). At least 1, at most the span."""
    chain: str = "plant"
    """Where a horizon's first n points come from: 'plant' (the plant's measured state), or the previous
    horizon's 'estimated' (qRealEst) or 'optimized' (qOpt) trajectory at the new start. The paper: "The last two
    points of a given horizon were used as the first two initial points of the next horizon"."""
    dt: float = 1e-3
    """Time step [s] of the grid, the plant and the nominal."""
    T: float = 6.0
    """Simulated time [s]."""
    bound: float = 1e3
    """A run whose |q| or |q'| exceeds this stops with status 'diverged'."""
    q0_offset: List[float] = field(default_factory=lambda: [0.0, 0.0])
    """Plant's initial position minus the nominal's [m]."""
    qd0_offset: List[float] = field(default_factory=lambda: [0.0, 0.0])
    """Plant's initial velocity minus the nominal's [m/s]."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    constraint: ConstraintConfig = field(default_factory=ConstraintConfig)


_GROUPS = {"plant": PlantConfig, "cost": CostConfig, "optimizer": OptimizerConfig, "tracking": TrackingConfig,
           "constraint": ConstraintConfig}


@functools.lru_cache(maxsize=None)
def _fields(cls) -> dict:
    """``{name: Field}`` of a config dataclass (cached: read-only)."""
    return {f.name: f for f in dataclasses.fields(cls)}


def _shallow(obj) -> dict:
    """``dataclasses.asdict`` of a flat config dataclass (lists copied), without its recursive deep copy."""
    return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in
            ((k, getattr(obj, k)) for k in _fields(type(obj)))}


def _unknown(key: str, allowed) -> ConfigError:
    allowed = sorted(allowed)
    near = difflib.get_close_matches(key.split(".")[-1], allowed, n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    return ConfigError(f"unknown config key {key!r}{hint}; allowed: {', '.join(allowed)}")


def _kind(f: dataclasses.Field) -> str:
    """The declared type of field ``f`` as a name: bool, int, float, str, List[float], ..."""
    return f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))


_NUMERIC_KINDS = ("int", "float", "List[float]")


@functools.lru_cache(maxsize=None)
def _numeric_keys() -> tuple:
    return tuple(numeric_keys_uncached().items())


def numeric_keys() -> dict:
    """Every numeric key of :class:`SimulationConfig` and its groups (dotted name -> int, float or List[float])."""
    return dict(_numeric_keys())


def numeric_keys_uncached() -> dict:
    """Every numeric key of :class:`SimulationConfig` and its groups (dotted name -> int, float or List[float])."""
    out = {k: _kind(f) for k, f in _fields(SimulationConfig).items()
           if k not in _GROUPS and _kind(f) in _NUMERIC_KINDS}
    for g, cls in _GROUPS.items():
        out.update({f"{g}.{k}": _kind(f) for k, f in _fields(cls).items() if _kind(f) in _NUMERIC_KINDS})
    return out


def _check_finite(key: str, value, kind: str) -> None:
    """Raise :class:`ConfigError` if a numeric value (or an entry of a numeric list) is nan or +-inf."""
    t = type(value)
    if t is float:
        if value - value == 0.0:  # finite (inf - inf and nan - nan are nan); the common case, checked first
            return
        if kind in ("int", "float"):
            raise ConfigError(f"{key}={value!r} must be a finite number")
        return
    if t is int or t is bool or t is str or value is None:
        return
    if kind.startswith("List"):
        try:
            items = list(value)
        except TypeError:
            return  # not a list: the type check reports it
        for i, v in enumerate(items):
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
                raise ConfigError(f"{key}={items!r} must hold finite numbers (entry {i} is {v!r})")
    elif kind in ("int", "float"):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isfinite(value):
            raise ConfigError(f"{key}={value!r} must be a finite number")


def _coerce(key: str, value, f: dataclasses.Field):
    """Check and convert one value to the declared type of field ``f`` (numbers must be finite)."""
    t = _kind(f)
    _check_finite(key, value, t)
    if t == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    if t == "int":
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return int(value)
    if t == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if t == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    if t.startswith("List"):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        try:
            return [float(v) for v in value]
        except (TypeError, ValueError):
            raise ConfigError(f"{key} must be a list of numbers, got {value!r}") from None
    return value


def coerce_value(key: str, value):
    """``value`` typed for config key ``key`` (dotted for a group key) as :func:`apply_overrides` types it, and
    checked finite; :class:`ConfigError` for an unknown key or a wrong type (ranges are not checked here)."""
    top = _fields(SimulationConfig)
    if "." in key:
        g, name = key.split(".", 1)
        gf = _fields(_GROUPS[g]) if g in _GROUPS else {}
        if name not in gf:
            raise _unknown(key, [f"{g}.{n}" for n in gf] if gf else [*top])
        return _coerce(key, value, gf[name])
    if key not in top or key in _GROUPS:
        raise _unknown(key, [k for k in top if k not in _GROUPS])
    return _coerce(key, value, top[key])


def apply_overrides(config: SimulationConfig, overrides: dict) -> SimulationConfig:
    """A copy of ``config`` with overrides applied.

    Keys are top-level fields (``horizon=10``), dotted group keys (``"optimizer.iterations": 5``) or a
    group name with a dict (``optimizer={"iterations": 5}``). Unknown keys and wrong types raise
    :class:`ConfigError`.
    """
    top = _fields(SimulationConfig)
    groups = {g: _shallow(getattr(config, g)) for g in _GROUPS}
    values = {k: getattr(config, k) for k in top if k not in _GROUPS}
    flat = {}
    for key, v in overrides.items():
        if key in _GROUPS and isinstance(v, dict):
            flat.update({f"{key}.{k}": vv for k, vv in v.items()})
        else:
            flat[key] = v
    for key, v in flat.items():
        if "." in key:
            g, name = key.split(".", 1)
            if g not in _GROUPS:
                raise _unknown(key, [*top])
            gf = _fields(_GROUPS[g])
            if name not in gf:
                raise _unknown(key, [f"{g}.{n}" for n in gf])
            groups[g][name] = _coerce(key, v, gf[name])
        else:
            if key not in top or key in _GROUPS:
                raise _unknown(key, [k for k in top if k not in _GROUPS] + [f"{g}.<key>" for g in _GROUPS])
            values[key] = _coerce(key, v, top[key])
    # every numeric value, also those the overrides did not touch, is finite before any class is built
    for k, f in top.items():
        if k not in _GROUPS:
            _check_finite(k, values[k], _kind(f))
    for g, cls in _GROUPS.items():
        for k, f in _fields(cls).items():
            _check_finite(f"{g}.{k}", groups[g][k], _kind(f))
    built = {}
    for g, cls in _GROUPS.items():
        try:
            built[g] = cls(**groups[g])
        except ValueError as e:  # the settings classes check their values on construction
            raise ConfigError(str(e)) from None
    return _canonical(SimulationConfig(**values, **built))


def to_dict(config: SimulationConfig) -> dict:
    """Nested plain dict (lists stay lists)."""
    return dataclasses.asdict(config)


def from_dict(d: dict) -> SimulationConfig:
    """Inverse of :func:`to_dict`, checking every key and type (missing keys keep their defaults)."""
    return apply_overrides(SimulationConfig(), {k: v for k, v in d.items()})


def flatten(config: SimulationConfig) -> dict:
    """One level of dotted keys: ``{"horizon": 6, "optimizer.iterations": 21, ...}``."""
    out = {}
    for k in _fields(SimulationConfig):
        v = getattr(config, k)
        if k in _GROUPS:
            out.update({f"{k}.{kk}": vv for kk, vv in _shallow(v).items()})
        else:
            out[k] = list(v) if isinstance(v, (list, tuple)) else v
    return out


def _check(cond: bool, msg: str):
    if not cond:
        raise ConfigError(msg)


def validate(config: SimulationConfig) -> SimulationConfig:
    """Check every value; raise :class:`ConfigError` with a one-line message, else return ``config``.

    The scenario name is checked by :func:`fpirhc.runs.scenarios.validate`, which knows the presets.
    """
    c, p = config, config.plant
    for key, kind in _numeric_keys():  # nan / inf / -inf anywhere, whatever its range below
        g, _, name = key.rpartition(".")
        _check_finite(key, getattr(getattr(c, g) if g else c, name), kind)
    _check(c.controller in CONTROLLERS, f"controller={c.controller!r} unknown; allowed: {', '.join(CONTROLLERS)}")
    _check(p.name in PLANTS, f"plant.name={p.name!r} unknown; allowed: {', '.join(PLANTS)}")
    sized = p.name in SIZED_PLANTS
    if sized:
        _check(isinstance(p.dof, int) and not isinstance(p.dof, bool) and 1 <= p.dof <= MAX_DOF,
               f"plant.dof={p.dof!r} outside 1..{MAX_DOF}; allowed: an integer number of oscillators for plant.name={p.name}")
    else:
        _check(p.dof == 0, f"plant.dof={p.dof!r} applies to plant.name=chain or third_order (scenario=chain, "
                           f"third_order) only; plant.name={p.name} takes its size from plant.m")
    dof = plant_dof(p)
    n = plant_order(p.name)
    pattern = len(p.m) if sized else dof  # the sized plants repeat their lists' first len(m) entries
    _check(isinstance(c.horizon, int) and c.horizon >= n + 2,
           f"horizon={c.horizon!r} too short; allowed: an integer >= {n + 2} (order {n} + 2)")
    _check(c.dt > 0, f"dt={c.dt!r} must be > 0")
    _check(c.T > 0, f"T={c.T!r} must be > 0")
    _check(c.T >= c.horizon * c.dt, f"T={c.T} shorter than one horizon ({c.horizon} x dt={c.dt})")
    _check(c.bound > 0, f"bound={c.bound!r} must be > 0")
    for name in ("m", "k", "L0", "b", "a", "factor_m", "factor_k", "factor_L0", "factor_b", "factor_a"):
        v = getattr(p, name)
        _check(len(v) >= max(pattern, 1), f"plant.{name} has {len(v)} entries; allowed: {max(pattern, 1)} "
                                          f"({'the pattern: len(plant.m)' if sized else 'one per oscillator'})")
    _check(all(m > 0 for m in p.m[:pattern]), f"plant.m={p.m} must be positive")
    if p.name == "third_order":
        _check(c.constraint.velocity == "forward", f"constraint.velocity={c.constraint.velocity} needs a second-order "
                                                   f"plant; plant.name=third_order takes 'forward' only")
        _check(p.tau >= c.dt, f"plant.tau={p.tau!r} must be >= dt={c.dt!r} (explicit Euler of the lag)")
        _check(not p.model_error or p.tau * p.factor_tau >= c.dt,
               f"plant.factor_tau={p.factor_tau!r} gives an approximate tau {p.tau * p.factor_tau:g} < dt={c.dt!r}")
    coupled = dof > 1 and p.k12 != 0
    _check(not coupled or p.sigma >= 1,
           f"plant.sigma={p.sigma!r} must be >= 1 (the coupling's derivative) when k12 != 0")
    if p.model_error:  # the approximate model: exact times the factors, checked like the exact one
        _check(all(f > 0 for f in p.factor_m[:pattern]),
               f"plant.factor_m={p.factor_m} must be positive (the approximate masses)")
        _check(not (coupled and p.factor_k12 != 0) or p.sigma * p.factor_sigma >= 1,
               f"plant.factor_sigma={p.factor_sigma!r} gives an approximate sigma {p.sigma * p.factor_sigma:g} < 1 "
               f"(must be >= 1 when k12 != 0)")
    _check(p.name != "coupled_vdp" or len(p.m) == 2, f"plant.m has {len(p.m)} entries; coupled_vdp needs 2 (use vdp_chain)")
    for key in ("q0_offset", "qd0_offset"):  # the sized plants repeat them like their pattern
        need = 1 if sized else dof
        _check(len(getattr(c, key)) >= need, f"{key} has {len(getattr(c, key))} entries; allowed: {need}")
    k = c.cost
    for key in ("A_c", "A_t", "A_f"):
        _check(getattr(k, key) > 0, f"cost.{key}={getattr(k, key)!r} must be > 0")
    for key in ("alpha_c", "alpha_t", "alpha_f"):
        _check(getattr(k, key) >= 1, f"cost.{key}={getattr(k, key)!r} must be >= 1")
    _check(k.B_u >= 0, f"cost.B_u={k.B_u!r} must be >= 0")
    _check(k.M > 0 or not k.tamed, f"cost.M={k.M!r} must be > 0")
    _check(c.optimizer.lm_mu >= 0, f"optimizer.lm_mu={c.optimizer.lm_mu!r} must be >= 0")
    _check_grid(c)
    # optimizer, tracking and constraint values are checked when their settings objects are constructed
    conflict = constraint_conflict(c.optimizer, c.constraint)
    _check(not conflict, conflict)
    if c.optimizer.rule == "ipopt":
        from ..method import _ipopt

        _check(_ipopt.available(), "optimizer.rule=ipopt needs casadi: pip install 'fpirhc[bench]'")
    return config


def _check_grid(c: SimulationConfig) -> None:
    """horizon_dt a whole multiple of dt, replan_every within the horizon's span, the modes that need them."""
    _check(c.horizon_dt >= 0 and c.horizon_dt < float("inf"), f"horizon_dt={c.horizon_dt!r} must be >= 0 (0 = dt)")
    ratio = c.horizon_dt / c.dt if c.horizon_dt else 1.0
    _check(round(ratio) >= 1 and abs(ratio - round(ratio)) <= 1e-9 * ratio,
           f"horizon_dt={c.horizon_dt!r} must be a whole multiple of dt={c.dt!r} (or 0 = dt)")
    span = (c.horizon - plant_order(c.plant.name)) * int(round(ratio))  # K horizon steps of r plant steps
    _check(0 <= c.replan_every <= span,
           f"replan_every={c.replan_every!r} outside 1..{span} (the horizon's span in plant steps; 0 = the span)")
    _check(c.T >= (c.replan_every or span) * c.dt,
           f"T={c.T} shorter than one replanning interval ({c.replan_every or span} x dt={c.dt})")
    _check(round(ratio) == 1 or c.tracking.target != "optimized",
           "tracking.target=optimized needs horizon_dt = dt (qOpt lives on the horizon's grid); use estimated")
    _check(c.chain in CHAINS, f"chain={c.chain!r} unknown; allowed: {', '.join(CHAINS)}")
    _check(round(ratio) == 1 or (c.tracking.target != "predicted" and c.chain != "optimized"),
           "tracking.target=predicted and chain=optimized need horizon_dt = dt (qOpt lives on the horizon's grid)")
    _check(c.optimizer.warm_start != "shift" or (c.replan_every or span) % int(round(ratio)) == 0,
           "optimizer.warm_start=shift needs replan_every to be a whole number of horizon steps (horizon_dt / dt)")
    _check(c.tracking.mode != "direct" or c.tracking.target != "nominal",
           "tracking.mode=direct applies the optimised forces; it needs tracking.target=estimated or optimized")


def _canonical(c: SimulationConfig) -> SimulationConfig:
    """The same reading spelled one way, so that it has one run id: ``horizon_dt = dt`` is 0 (the default) and a
    ``replan_every`` equal to the horizon's span is 0."""
    c.horizon_dt, c.replan_every = canonical_grid(c.horizon_dt, c.dt, c.replan_every, c.horizon,
                                                  plant_order(c.plant.name))
    return c


def canonical_grid(horizon_dt: float, dt: float, replan_every: int, horizon: int, order: int = 2) -> tuple:
    """``(horizon_dt, replan_every)`` spelled one way (see :func:`_canonical`); ``order``: the plant's."""
    if horizon_dt > 0 and dt > 0 and abs(horizon_dt / dt - 1.0) <= 1e-9:
        horizon_dt = 0.0
    ratio = horizon_dt / dt if horizon_dt > 0 and dt > 0 else 1.0
    if replan_every > 0 and abs(ratio - round(ratio)) <= 1e-9 * ratio and replan_every == (horizon - order) * round(ratio):
        replan_every = 0
    return horizon_dt, replan_every


def flat_overrides(base: dict, overrides: dict) -> dict:
    """``flatten(apply_overrides(config, overrides))`` computed from ``base = flatten(config)``: every value typed
    as :func:`apply_overrides` types it, the grid spelled canonically, but nothing validated (the run id of a
    job, before deciding whether its config must be built at all). Unknown keys raise :class:`ConfigError`."""
    top = _fields(SimulationConfig)
    out = dict(base)
    for key, v in overrides.items():
        if key in _GROUPS and isinstance(v, dict):
            items = [(f"{key}.{k}", vv) for k, vv in v.items()]
        else:
            items = [(key, v)]
        for k, vv in items:
            if "." in k:
                g, name = k.split(".", 1)
                gf = _fields(_GROUPS[g]) if g in _GROUPS else {}
                if name not in gf:
                    raise ConfigError(f"unknown config key {k!r}")
                out[k] = _coerce(k, vv, gf[name])
            else:
                if k not in top or k in _GROUPS:
                    raise ConfigError(f"unknown config key {k!r}")
                out[k] = _coerce(k, vv, top[k])
    out["horizon_dt"], out["replan_every"] = canonical_grid(out["horizon_dt"], out["dt"], out["replan_every"],
                                                            out["horizon"], plant_order(out["plant.name"]))
    return out

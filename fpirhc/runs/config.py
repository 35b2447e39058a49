"""Configuration: one dataclass per group, the same classes for the library and for Hydra.

``SimulationConfig`` is the whole run; its groups ``plant``, ``cost``, ``optimizer`` and ``tracking``
mirror the ``conf/`` folders. :func:`fpirhc.runs.validate.validate` checks a config and raises :class:`ConfigError` with a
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

from ..method.settings import ConstraintSettings, OptimizerSettings, TrackingSettings
from .plants import MAX_DOF, PLANTS, SIZED_PLANTS, plant_dof, plant_order

__all__ = ["ConfigError", "PlantConfig", "CostConfig", "OptimizerConfig", "TrackingConfig", "ConstraintConfig",
           "SimulationConfig", "PLANTS", "SIZED_PLANTS", "MAX_DOF", "CONTROLLERS", "LATER_KEYS", "plant_order",
           "plant_dof", "apply_overrides", "to_dict", "from_dict", "flatten", "numeric_keys"]

CONTROLLERS = ("rhc", "none")
"""'rhc': the FPI-based adaptive RHC; 'none': free motion (paper Figs. 2-3)."""


LATER_KEYS = {"horizon_dt": 0.0, "replan_every": 0, "tracking.mode": "track", "chain": "plant",
              "optimizer.warm_start": "none", "tracking.integral_ref": "track", "optimizer.block": "all",
              "optimizer.hessian": "exact", "constraint.scale": "acceleration", "constraint.velocity": "forward",
              "plant.dof": 0, "plant.tau": 0.05, "plant.factor_tau": 1.0,
              "optimizer.stop": "tol", "optimizer.indefinite": "convex"}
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

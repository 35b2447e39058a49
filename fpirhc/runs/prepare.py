"""Validation of a sweep's command line before anything starts: :func:`prepare` composes every job.

Bad input raises :class:`SweepError` with a one-line message naming the key and the allowed values;
the driver (:mod:`fpirhc.runs.sweep`) prints it and exits 2 with no job started and the store untouched.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field

from . import hydra as _hydra
from . import config as _config
from .config import ConfigError, SimulationConfig, apply_overrides, flatten
from .store import run_id

__all__ = ["prepare", "Job", "SweepError", "load_sweep", "available_sweeps", "PROG"]

PROG = "fpirhc.sweep"
_GROUPS = tuple(_config._GROUPS)  # the config groups (conf/<group>/*.yaml), as the schema has them
LAUNCHER_BACKENDS = ("fork", "loky", "threading", "dask")
"""``hydra.launcher.backend`` values of the default (pool) launcher."""


class SweepError(Exception):
    """Bad input: the message is one line naming the key and the allowed values."""


@dataclass
class Job:
    """One job of a sweep as the driver predicts it (Hydra numbers them in the same order).

    ``combo``: the overrides Hydra hands to the launcher for it; ``options``: its runner keys (store,
    force, progress, fail_at_horizon) as composed.
    """

    num: int
    overrides: list
    config: SimulationConfig
    run_id: str
    outcome: dict = field(default_factory=dict)
    combo: list = field(default_factory=list)
    options: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------- sweeps/
def available_sweeps() -> list[str]:
    return sorted(p.stem for p in _hydra.sweeps_dir().glob("*.yaml"))


def load_sweep(name: str) -> list[str]:
    """The overrides of the named sweep ``sweeps/<name>.yaml`` (key: value in Hydra override syntax)."""
    import yaml

    path = _hydra.sweeps_dir() / f"{name}.yaml"
    if not path.is_file():
        raise SweepError(f"sweep={name!r} unknown; allowed: {', '.join(available_sweeps())}")
    data = yaml.safe_load(path.read_text()) or {}
    params = data.get("params") or {}
    if not isinstance(params, dict):
        raise SweepError(f"sweep={name!r}: {path} needs a 'params:' mapping of key: values")
    out = []
    for k, v in params.items():
        if isinstance(v, (list, tuple)):
            v = ",".join(_fmt(x) for x in v)
        out.append(f"{k}={_fmt(v)}")
    return out


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _bare(key: str) -> str:
    return key.lstrip("+~").split("@")[0]


# --------------------------------------------------------------------------------------------- checks
def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def _hydra_error(e: BaseException) -> str:
    parts = []
    while e is not None and len(parts) < 3:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if first not in parts and "$VALUE" not in first:
            parts.append(first)
        e = e.__cause__ or e.__context__
    return _one_line(": ".join(parts))


def _group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (_hydra.conf_dir() / group).glob("*.yaml"))


_SIM_KEYS = None


def _sim_keys() -> set:
    global _SIM_KEYS
    if _SIM_KEYS is None:
        _SIM_KEYS = set(flatten(SimulationConfig()))
    return _SIM_KEYS


def _values(o) -> list:
    if o.is_sweep_override():
        if not o.is_discrete_sweep():
            raise SweepError(f"{o.key_or_group}: only comma lists and range() sweeps are supported, got {o.input_line!r}")
        return list(o.sweep_iterator())
    return [o.value()]


def _check_override(o):
    """Check one parsed override's key and every value (one-line :class:`SweepError` on bad input)."""
    key = o.key_or_group
    if (key == "hydra" or key.startswith(("hydra.", "hydra/"))) and o.is_sweep_override():
        raise SweepError(f"{o.input_line!r}: sweeping over Hydra's own configuration is not supported")
    if key.startswith("hydra/"):
        from hydra.core.global_hydra import GlobalHydra
        allowed = sorted(GlobalHydra.instance().config_loader().get_group_options(key))
        for v in _values(o):
            if v not in allowed:
                raise SweepError(f"{key}={v!r} unknown; allowed: {', '.join(allowed)}")
        return
    if key.startswith("hydra.launcher."):
        _check_launcher_option(key[len("hydra.launcher."):], o.value())
        return
    if key == "hydra" or key.startswith("hydra."):
        return
    if o.is_delete():
        raise SweepError(f"{o.input_line!r}: deleting keys is not supported")
    values = _values(o)
    if key in ("store", "force", "progress", "fail_at_horizon"):
        if len(values) != 1:
            raise SweepError(f"{key} takes one value, got the sweep {o.input_line!r}")
        v = values[0]
        if key == "store" and not (isinstance(v, str) and v):
            raise SweepError(f"store={v!r} must be a folder path")
        if key in ("force", "progress") and not isinstance(v, bool):
            raise SweepError(f"{key}={v!r} must be true or false")
        if key == "fail_at_horizon" and (isinstance(v, bool) or not isinstance(v, int)):
            raise SweepError(f"fail_at_horizon={v!r} must be an integer (test-only key)")
        return
    if key == "scenario":
        from .scenarios import SCENARIOS
        for v in values:
            if v not in SCENARIOS:
                raise SweepError(f"scenario={v!r} unknown; allowed: {', '.join(SCENARIOS)}")
        return
    if key in _GROUPS:
        allowed = _group_options(key)
        for v in values:
            if v not in allowed:
                fields = ", ".join(sorted(k.split('.', 1)[1] for k in _sim_keys() if k.startswith(key + ".")))
                raise SweepError(f"{key}={v!r} unknown; allowed: {', '.join(allowed)} (files in conf/{key}/); "
                                 f"or set single values, e.g. {key}.<key>=value with <key> one of: {fields}")
        return
    if key not in _sim_keys():
        runner = ("store", "force", "sweep", "scenario", "progress")
        near = difflib.get_close_matches(key, runner, n=1, cutoff=0.75) if "." not in key else []
        if near:
            raise SweepError(f"unknown config key {key!r} (did you mean {near[0]!r}?); runner keys: "
                             f"{', '.join(runner)}; config keys: see python -m {PROG} --help")
    for v in values:
        if isinstance(v, str) and "${" in v:
            continue  # an interpolation: checked after composition
        try:
            apply_overrides(SimulationConfig(), {key: v})
        except ConfigError as e:
            raise SweepError(str(e)) from None


def _check_launcher_option(name: str, v):
    """The default launcher's own keys (other launchers' keys are checked by Hydra when it starts them)."""
    if name == "backend" and v not in LAUNCHER_BACKENDS:
        raise SweepError(f"hydra.launcher.backend={v!r} unknown; allowed: {', '.join(LAUNCHER_BACKENDS)}")
    if name == "backend" and v == "fork":
        import multiprocessing
        if "fork" not in multiprocessing.get_all_start_methods():
            raise SweepError("hydra.launcher.backend=fork: this OS cannot fork processes; use hydra.launcher.backend=loky")
    if name in ("n_jobs", "chunk_size") and (isinstance(v, bool) or not isinstance(v, int) or v == 0
                                             or v < (1 if name == "chunk_size" else -1)):
        allowed = "an integer >= 1" if name == "chunk_size" else "an integer >= 1, or -1 (all cores)"
        raise SweepError(f"hydra.launcher.{name}={v!r} must be {allowed}")
    if name == "batch_size" and not (v == "auto" or (isinstance(v, int) and not isinstance(v, bool) and v >= 1)):
        raise SweepError(f"hydra.launcher.batch_size={v!r} must be an integer >= 1 or auto")
    if name == "progress" and v is not None and not isinstance(v, bool):
        raise SweepError(f"hydra.launcher.progress={v!r} must be true, false or null")
    if name == "backend" and v == "dask":
        import importlib.util
        if importlib.util.find_spec("distributed") is None:
            raise SweepError("hydra.launcher.backend=dask needs dask.distributed: pip install 'fpirhc[dask]'")
    if name == "address" and v is not None and not (isinstance(v, str) and v):
        raise SweepError(f"hydra.launcher.address={v!r} must be a scheduler address, e.g. tcp://host:8786")


def _normalise(args: list[str]) -> list[str]:
    """``horizon=N`` -> ``++horizon=N`` (horizon is not in the primary config); others unchanged."""
    out = []
    for a in args:
        k = a.split("=", 1)[0]
        if k in _hydra.ADD_KEYS:
            a = "++" + a
        out.append(a)
    return out


def _merge_sweep(args: list[str]) -> list[str]:
    """Expand ``sweep=NAME`` into its overrides; the user's own overrides of the same key win."""
    sweeps = [a for a in args if a.split("=", 1)[0] == "sweep"]
    rest = [a for a in args if a.split("=", 1)[0] != "sweep"]
    if not sweeps:
        return rest
    if len(sweeps) > 1 or "," in sweeps[0]:
        raise SweepError(f"sweep takes one name, got {' '.join(sweeps)!r}; allowed: {', '.join(available_sweeps())}")
    name = sweeps[0].split("=", 1)[1]
    mine = {_bare(a.split("=", 1)[0]) for a in rest}
    return [a for a in load_sweep(name) if _bare(a.split("=", 1)[0]) not in mine] + rest


def _is_structural(o) -> bool:
    """A group choice (scenario=, plant=, hydra/launcher=) or a Hydra key: needs a real composition."""
    k = o.key_or_group
    return k in ("scenario",) + _GROUPS or k == "hydra" or k.startswith(("hydra.", "hydra/")) or o.package is not None


def _fast_compose(compose, parser, combo, bases: dict):
    """Compose a job as Hydra would, composing once per distinct set of group choices.

    The group choices are composed by Hydra (cached); the plain ``key=value`` overrides are then set on
    a copy with OmegaConf, which applies the same typed schema. Returns None when anything is unusual
    (the caller then composes the whole job with Hydra, which also gives the proper error message).
    """
    import copy

    from omegaconf import OmegaConf, open_dict

    try:
        parsed = [parser.parse_overrides([c])[0] for c in combo]
        structural = tuple(c for c, o in zip(combo, parsed) if _is_structural(o))
        if structural not in bases:
            bases[structural] = compose("config", overrides=list(structural))
        cfg = copy.deepcopy(bases[structural])
        for o in parsed:
            if _is_structural(o):
                continue
            if o.is_delete() or o.is_sweep_override():
                return None
            value = o.value()
            if isinstance(value, (dict, list)) and any(isinstance(v, (dict, list)) for v in
                                                       (value.values() if isinstance(value, dict) else value)):
                return None
            if o.is_add() or o.is_force_add():
                if o.is_add() and OmegaConf.select(cfg, o.key_or_group, default="__absent__") != "__absent__" \
                        and OmegaConf.select(cfg, o.key_or_group) is not None:
                    return None  # Hydra: "Could not append"; let it say so
                with open_dict(cfg):
                    OmegaConf.update(cfg, o.key_or_group, value, merge=False, force_add=True)
            else:
                if OmegaConf.select(cfg, o.key_or_group, default="__absent__") == "__absent__":
                    return None
                OmegaConf.update(cfg, o.key_or_group, value, merge=False)
        return cfg
    except Exception:  # noqa: BLE001 - fall back to a full composition
        return None


def prepare(args: list[str], fast: bool = True) -> tuple[list[str], list[Job]]:
    """Validate a command line; return (the overrides to hand to Hydra, the predicted jobs).

    Raises :class:`SweepError` (one line) on bad input; composes every job (``fast``: Hydra composes each
    distinct set of group choices once, the values are set on copies) and validates its
    :class:`SimulationConfig` with :func:`fpirhc.runs.config.validate`.
    """
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    _hydra.register_configs()
    args = _normalise(_merge_sweep([a for a in args if a not in ("-m", "--multirun")]))
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(_hydra.conf_dir()), version_base="1.3", job_name="fpirhc_sweep"):
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        parsed = []
        for a in args:
            try:
                parsed.append(parser.parse_overrides([a])[0])
            except HydraException as e:
                raise SweepError(f"cannot parse {a!r}: {_hydra_error(e)}") from None
        # the same key twice: the last one wins (as in Hydra's sweeper), and only it is handed over
        last = {}
        for i, o in enumerate(parsed):
            last[_bare(o.key_or_group)] = i
        keep = sorted(last.values())
        parsed = [parsed[i] for i in keep]
        args = [args[i] for i in keep]
        for o in parsed:
            _check_override(o)
        try:
            combos = BasicSweeper.split_arguments(parsed, None)[0]
        except HydraException as e:
            raise SweepError(_hydra_error(e)) from None
        # how each fixed override reads in the job list: as typed (Hydra re-escapes interpolations)
        typed = {}
        for o in parsed:
            if not o.is_sweep_override():
                typed[f"{o.get_key_element()}={o.get_value_element_as_str()}"] = o.input_line
        jobs = []
        bases: dict = {}
        for num, combo in enumerate(combos):
            cfg = _fast_compose(compose, parser, combo, bases) if fast else None
            if cfg is None:
                try:
                    cfg = compose("config", overrides=list(combo))
                except Exception as e:  # noqa: BLE001 - Hydra's composition errors, made one line
                    raise SweepError(f"{_hydra_error(e)} (job {' '.join(combo)})") from None
            try:
                sim = _hydra.job_config(cfg)
            except ConfigError as e:
                raise SweepError(f"{e}" + (f" (job {' '.join(combo)})" if len(combos) > 1 else "")) from None
            shown = [typed.get(c, c) for c in combo if not c.startswith(("hydra.", "hydra/", "store=", "force="))]
            jobs.append(Job(num, shown, sim, run_id(sim), combo=list(combo), options=_hydra.runner_options(cfg)))
    GlobalHydra.instance().clear()
    return args, jobs

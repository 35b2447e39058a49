"""Hydra glue for :mod:`fpirhc.sweep`: where the YAML lives, the structured schema, job configs.

The schema (``fpirhc_schema`` in Hydra's ConfigStore) is generated from
:class:`fpirhc.runs.config.SimulationConfig`, so it cannot drift from it: every field, with the same type, but
``Optional`` with default ``null``, meaning "the scenario preset's value". Only what the user (or a
``conf/<group>/<option>.yaml`` the user selected) sets is not null, and :func:`job_config` applies
exactly those keys on top of ``fpirhc.runs.scenarios.scenario_config(scenario)``. ``horizon`` is left out of
the schema on purpose (``+horizon=N`` must be able to add it); the runner keys ``store``, ``force``,
``progress`` and the test-only ``fail_at_horizon`` are added.
"""
from __future__ import annotations

import contextlib
import dataclasses
import typing
from dataclasses import field, make_dataclass
from pathlib import Path
from typing import Optional

from . import config as _config
from .config import SimulationConfig
from .scenarios import scenario_config

__all__ = ["conf_dir", "sweeps_dir", "register_configs", "register_schema", "RUNNER_KEYS", "ADD_KEYS", "job_config",
           "runner_options", "SCHEMA_NAME"]

SCHEMA_NAME = "fpirhc_schema"
RUNNER_KEYS = ("store", "force", "progress", "fail_at_horizon", "record", "record_every")
"""Keys of the sweep runner itself: not part of the simulation config nor of the run id."""
ADD_KEYS = ("horizon",)
"""SimulationConfig keys absent from the primary config (set with ``+key=`` / ``++key=``)."""

_PKG = Path(__file__).resolve().parent.parent  # the fpirhc package folder


def _data_dir(name: str) -> Path:
    """A YAML folder: the packaged copy (wheel: ``fpirhc/_<name>``), else the checkout's ``<name>/``."""
    for cand in (_PKG / f"_{name}", _PKG.parent / name):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"fpirhc: cannot find the {name}/ folder (looked in {_PKG / ('_' + name)} and "
                            f"{_PKG.parent / name}); reinstall the package")


def conf_dir() -> Path:
    """The Hydra config folder (``conf/`` at the repo root, packaged as ``fpirhc/_conf`` in a wheel)."""
    return _data_dir("conf")


def sweeps_dir() -> Path:
    """The named-sweep folder (``sweeps/`` at the repo root, packaged as ``fpirhc/_sweeps``)."""
    return _data_dir("sweeps")


def _null_fields(cls, skip=()) -> list:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.name in skip or f.name in _config._GROUPS:
            continue
        out.append((f.name, Optional[hints[f.name]], field(default=None)))
    return out


_SCHEMA_CACHE: dict = {}


def schema_class():
    """The primary structured config (a dataclass): SimulationConfig's fields, all nullable, no horizon."""
    if "primary" in _SCHEMA_CACHE:
        return _SCHEMA_CACHE["primary"]
    groups = []
    for g, cls in _config._GROUPS.items():
        gcls = make_dataclass(f"{cls.__name__}Overrides", _null_fields(cls))
        groups.append((g, gcls, field(default_factory=gcls)))
    top = _null_fields(SimulationConfig, skip=("scenario",) + ADD_KEYS)
    runner = [
        ("scenario", str, field(default="fig9")),
        ("store", Optional[str], field(default=None)),
        ("force", bool, field(default=False)),
        ("progress", Optional[bool], field(default=None)),
        ("fail_at_horizon", Optional[int], field(default=None)),
        ("record", str, field(default="full")),
        ("record_every", int, field(default=1)),
    ]
    cls = make_dataclass("SweepConfig", runner + top + groups)
    cls.__module__ = __name__
    _SCHEMA_CACHE["primary"] = cls
    return cls


def register_schema() -> None:
    """Store the primary schema as ``fpirhc_schema`` in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name=SCHEMA_NAME, node=schema_class())


def _plain(cfg) -> dict:
    from omegaconf import DictConfig, OmegaConf

    if isinstance(cfg, DictConfig):
        d = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    else:
        d = dict(cfg)
    d.pop("hydra", None)
    return d


def user_overrides(cfg) -> tuple[str, dict]:
    """``(scenario, {dotted key: value})`` of every non-null simulation key of a composed config."""
    d = _plain(cfg)
    scenario = d.pop("scenario", _config.SimulationConfig.scenario)
    out: dict = {}
    for k, v in d.items():
        if k in RUNNER_KEYS:
            continue
        if k in _config._GROUPS and isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items() if vv is not None})
        elif v is not None:
            out[k] = v
    return scenario, out


def job_config(cfg) -> SimulationConfig:
    """The validated :class:`SimulationConfig` of a composed job config: preset + the keys set."""
    scenario, overrides = user_overrides(cfg)
    return scenario_config(scenario, **overrides)


def runner_options(cfg) -> dict:
    """The runner keys of a composed config (store, force, progress, fail_at_horizon)."""
    d = _plain(cfg)
    return {k: d.get(k) for k in RUNNER_KEYS}


def register_configs() -> None:
    """Register the structured configs with Hydra's ConfigStore (schema for ``conf/``)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="simulation_schema", node=SimulationConfig)
    for g, cls in _config._GROUPS.items():
        # under schema/, not in the conf/ groups: `plant=...` must only offer the YAML options
        cs.store(group="schema", name=g, node=cls)
    # the sweep's primary schema (conf/config.yaml): the same fields, nullable, without `horizon`
    register_schema()
    register_launchers()


@contextlib.contextmanager
def known_mode(args: list):
    """Hydra's ``main`` composes the whole config once only to read ``hydra.mode`` (``Hydra.get_mode``), then
    again to run it. fpirhc's conf/config.yaml sets ``hydra.mode: MULTIRUN``; where no override of the sweep
    (``args``, the sweep file merged in) names ``hydra.mode``, that is the answer, and the first composition is
    skipped (~0.1 s of every sweep's start-up). Otherwise, or on a Hydra without ``get_mode``, nothing changes."""
    try:
        from hydra._internal.hydra import Hydra
        from hydra.types import RunMode
    except ImportError:  # another Hydra: its own way
        yield
        return
    if not hasattr(Hydra, "get_mode") or any("hydra.mode" in a.split("=", 1)[0] for a in args):
        yield
        return
    original = Hydra.get_mode
    Hydra.get_mode = lambda self, config_name, overrides: RunMode.MULTIRUN
    try:
        yield
    finally:
        Hydra.get_mode = original


def register_launchers() -> None:
    """Make sure Hydra knows fpirhc's launchers and sweeper (``hydra_plugins.fpirhc_launcher``).

    Hydra finds plugins by listing the ``hydra_plugins`` namespace package; an installed wheel is found
    that way, but an editable install's import hook cannot be listed, so the classes (and the configs the
    modules register) are added here as well. Idempotent.
    """
    import importlib

    from hydra.core.plugins import Plugins

    # scan first: Hydra's scan re-executes plugin modules already imported, which would define our classes twice
    plugins = Plugins.instance()
    names = ("pool_launcher", "prepared_sweeper", "chunked_submitit")
    mods = [importlib.import_module(f"hydra_plugins.fpirhc_launcher.{n}") for n in names]
    for cls in (mods[0].PoolLauncher, mods[1].PreparedSweeper, getattr(mods[2], "LocalChunkedLauncher", None),
                getattr(mods[2], "SlurmChunkedLauncher", None)):
        if cls is not None and f"{cls.__module__}.{cls.__name__}" not in plugins.class_name_to_class:
            plugins._register(cls)


def help_text(args: list, jobs: list, count: int = None) -> str:
    """``python -m fpirhc.sweep [overrides] --help``: usage, groups, and the effective config of the first job.

    ``args``/``jobs``: :func:`fpirhc.runs.prepare.prepare`'s result for the overrides given with ``--help``,
    so every key shows the value a job would run with (the chosen scenario's preset plus the keys set).
    """
    import dataclasses as _dc

    import yaml

    job = jobs[0]
    conf = yaml.safe_load((conf_dir() / "config.yaml").read_text())["hydra"]["help"]
    groups = {g: sorted(p.stem for p in (conf_dir() / g).glob("*.yaml"))
              for g in ("scenario",) + tuple(_config._GROUPS)}

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    class _Dumper(yaml.SafeDumper):  # block mappings, one key a line; lists on one line
        pass

    _Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))
    cfg = plain(_dc.asdict(job.config))
    runner = {k: job.options.get(k) for k in RUNNER_KEYS if k != "fail_at_horizon"}
    shown = " ".join(job.overrides) or "(none)"
    count = len(jobs) if count is None else count
    many = f"; job 0 of {count}" if count > 1 else ""
    lines = [
        conf["header"], "",
        "python -m fpirhc.sweep [sweep=NAME] [store=PATH] [force=true] [key=value ...] [--help]", "",
        "Every key=value may be a comma list (a sweep axis); every key not set keeps the scenario preset's",
        "value. Examples:",
        "  python -m fpirhc.sweep +horizon=6,10,20",
        "  python -m fpirhc.sweep scenario=fig5 +horizon=6,10,20 optimizer.iterations=1,21,100 cost.alpha_c=6,8",
        "  python -m fpirhc.sweep sweep=paper T=0.5",
        "  python -m fpirhc.sweep hydra/launcher=serial          (one job at a time)",
        "  python -m fpirhc.sweep scenario=fig5 --help           (the keys with the fig5 preset's values)", "",
        "== Config groups ==",
        *[f"{g}: {', '.join(opts)}" for g, opts in groups.items()], "",
        f"== Config: the values a job runs with (scenario {job.config.scenario}; overrides: {shown}{many}) ==",
        yaml.dump(cfg, Dumper=_Dumper, sort_keys=False, default_flow_style=False).rstrip(), "",
        "== Runner keys (not part of the run id; store null = $FPIRHC_STORE or ./results) ==",
        yaml.safe_dump(runner, sort_keys=False).rstrip(), "",
        conf["footer"],
    ]
    return "\n".join(lines)

"""Validation of a sweep's command line before anything starts: :func:`prepare` composes every job.

Bad input raises :class:`SweepError` with a one-line message naming the key and the allowed values;
the driver (:mod:`fpirhc.runs.sweep`) prints it and exits 2 with no job started and the store untouched.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Iterator, Optional

from . import hydra as _hydra
from .config import ConfigError, SimulationConfig
from .overrides import SweepError, _hydra_error, _one_line, _sample, check_override  # noqa: F401 (_one_line: sweep's)
from .quoting import quote_hint
from .validate import stored_bytes

__all__ = ["prepare", "plan", "SweepPlan", "Job", "SweepError", "load_sweep", "available_sweeps", "PROG", "FULL_CHECK"]

PROG = "fpirhc.sweep"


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


FULL_CHECK = 1000
"""A sweep of at most this many jobs has every job composed and validated before anything starts; a larger one
has every pair of its axes' values validated (and is composed job by job as it runs)."""


@dataclass
class SweepPlan:
    """A validated sweep: the overrides to hand to Hydra, the axes, the job count and the job composer.

    ``elements``: per key, the ``key=value`` strings Hydra's basic sweeper makes of it (one for a fixed key);
    the jobs are their cartesian product in this order, numbered from 0 (as Hydra numbers them).
    ``jobs``: every job, composed, when the sweep has at most :data:`FULL_CHECK` jobs (else None).
    ``sample``: ``(run id, estimated stored bytes, record level)`` of the
    jobs composed to check them (every job, or the pairs sample): the disk-space check.
    """

    args: list
    elements: list
    count: int
    composer: object
    jobs: Optional[list] = None
    sample: list = field(default_factory=list)

    def combos(self) -> Iterator[list]:
        return (list(c) for c in itertools.product(*self.elements))

    def check_combos(self) -> list:
        """Combos that put every pair of (sampled) values of every two axes together once."""
        axes = [_sample(e) for e in self.elements]
        base = [e[0] for e in axes]
        swept = [i for i, e in enumerate(axes) if len(e) > 1]
        out, seen = [list(base)], {tuple(base)}
        pairs = [(i, j) for a, i in enumerate(swept) for j in swept[a + 1:]] or [(i, i) for i in swept]
        for i, j in pairs:
            for a in axes[i]:
                for b in axes[j]:
                    c = list(base)
                    c[i], c[j] = a, b
                    if tuple(c) not in seen:
                        seen.add(tuple(c))
                        out.append(c)
        return out


def _elements(parsed) -> list:
    """Per key, the ``key=value`` strings of Hydra's basic sweeper (``BasicSweeper.split_arguments``)."""
    final: dict = {}
    for o in parsed:
        key = o.get_key_element()
        if o.is_sweep_override():
            final[key] = [f"{key}={v}" for v in o.sweep_string_iterator()]
        else:
            final[key] = [f"{key}={o.get_value_element_as_str()}"]
    return list(final.values())


def plan(args: list[str], store: Optional[str] = None, git_commit: Optional[str] = None,
         progress: Optional[bool] = None, full_check: int = FULL_CHECK, fast: bool = True) -> SweepPlan:
    """Validate a command line (every override, every value of every axis, and then every job or every pair of
    axis values composed and validated); raises :class:`SweepError` (one line) on bad input."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from .compose import Composer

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
                raise SweepError(f"cannot parse {a!r}: {_hydra_error(e)}{quote_hint(a)}") from None
        # the same key twice: the last one wins (as in Hydra's sweeper), and only it is handed over
        last = {}
        for i, o in enumerate(parsed):
            last[_bare(o.key_or_group)] = i
        keep = sorted(last.values())
        parsed = [parsed[i] for i in keep]
        args = [args[i] for i in keep]
        launcher = {o.key_or_group[len("hydra.launcher."):]: o.value() for o in parsed
                    if o.key_or_group.startswith("hydra.launcher.") and not o.is_sweep_override()}
        remote = launcher.get("backend") == "dask" and bool(launcher.get("address"))
        for o in parsed:
            check_override(o, remote)
        elements = _elements(parsed)
        count = 1
        for e in elements:
            count *= len(e)
        composer = Composer(parser, store=store, git_commit=git_commit, progress=progress, full_only=not fast)
        for o in parsed:
            composer.seed(o)
        sp = SweepPlan(args, elements, count, composer)
        combos = sp.combos() if count <= full_check else iter(sp.check_combos())
        jobs = []
        for num, combo in enumerate(combos):
            job = _compose_job(composer, num, combo, count)
            level = str(job.options.get("record") or "full")
            sp.sample.append((job.run_id, stored_bytes(job.config, level, int(job.options.get("record_every") or 1)),
                              level))
            if count <= full_check:
                jobs.append(job)
        sp.jobs = jobs if count <= full_check else None
    GlobalHydra.instance().clear()
    return sp


def _compose_job(composer, num: int, combo: list, count: int) -> "Job":
    try:
        spec = composer(num, combo)
    except ConfigError as e:
        raise SweepError(f"{e}" + (f" (job {' '.join(composer_shown(combo))})" if count > 1 else "")) from None
    except SweepError:
        raise
    except Exception as e:  # noqa: BLE001 - Hydra's composition errors, made one line
        raise SweepError(f"{_hydra_error(e)} (job {' '.join(combo)})") from None
    return Job(num, spec.overrides, spec.config, spec.run_id, combo=list(combo), options=composer.options(combo))


def composer_shown(combo) -> list:
    from .compose import shown_overrides
    return shown_overrides(combo)


def prepare(args: list[str], fast: bool = True) -> tuple[list[str], list[Job]]:
    """Validate a command line; return (the overrides to hand to Hydra, every job composed).

    Raises :class:`SweepError` (one line) on bad input. For a sweep of any size (the driver uses
    :func:`plan`, which composes the jobs of a large sweep lazily).
    """
    sp = plan(args, full_check=10 ** 12, fast=fast)
    return sp.args, sp.jobs


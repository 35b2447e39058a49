"""Validation of a sweep's command line before anything starts: :func:`prepare` composes every job.

Bad input raises :class:`SweepError` with a one-line message naming the key and the allowed values;
the driver (:mod:`fpirhc.runs.sweep`) prints it and exits 2 with no job started and the store untouched.
"""
from __future__ import annotations

import difflib
import itertools
from dataclasses import dataclass, field
from typing import Iterator, Optional

from . import hydra as _hydra
from . import config as _config
from .config import ConfigError, SimulationConfig, apply_overrides, flatten
from .quoting import quote_hint
from .validate import n_jobs_problem, stored_bytes
from .catalog import RECORD_LEVELS

__all__ = ["prepare", "plan", "SweepPlan", "Job", "SweepError", "load_sweep", "available_sweeps", "PROG", "FULL_CHECK"]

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
            raise SweepError(f"{o.key_or_group}: a grid takes comma lists and range() sweeps, got {o.input_line!r}; "
                             f"interval() is a search: add hydra/sweeper=optuna (fpirhc.runs.tune)")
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
    if key in ("store", "force", "progress", "fail_at_horizon", "record", "record_every"):
        if len(values) != 1:
            raise SweepError(f"{key} takes one value, got the sweep {o.input_line!r}{quote_hint(o.input_line)}")
        v = values[0]
        if key == "store" and not (isinstance(v, str) and v):
            raise SweepError(f"store={v!r} must be a folder path")
        if key in ("force", "progress") and not isinstance(v, bool):
            raise SweepError(f"{key}={v!r} must be true or false")
        if key == "fail_at_horizon" and (isinstance(v, bool) or not isinstance(v, int)):
            raise SweepError(f"fail_at_horizon={v!r} must be an integer (test-only key)")
        if key == "record" and v not in RECORD_LEVELS:
            raise SweepError(f"record={v!r} unknown; allowed: {', '.join(RECORD_LEVELS)}")
        if key == "record_every" and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise SweepError(f"record_every={v!r} must be an integer >= 1 (keep every k-th step)")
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
    if len(values) > LONG_AXIS:  # every value typed and finite; the whole check on the values that decide ranges
        try:
            for v in values:
                if not (isinstance(v, str) and "${" in v):
                    _config.coerce_value(key, v)
        except ConfigError as e:
            raise SweepError(str(e)) from None
        values = _range_sample(values)
    for v in values:
        if isinstance(v, str) and "${" in v:
            continue  # an interpolation: checked after composition
        try:
            apply_overrides(SimulationConfig(), {key: v})
        except ConfigError as e:
            raise SweepError(str(e)) from None


LONG_AXIS = 1000
"""An axis of more values than this has each value typed and checked finite, and the values that decide a range
(the smallest, the largest, those nearest 0 and 1, and a sample) checked in full: building a config for each of
100,000 values took most of the ten seconds before a 100,000-job sweep's first job."""


def _range_sample(values: list) -> list:
    nums = sorted({v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)})
    pick = list(_sample(values))
    if nums:
        pick += [nums[0], nums[-1]]
        for t in (0, 1):
            below = [v for v in nums if v < t]
            above = [v for v in nums if v >= t]
            pick += below[-1:] + above[:1]
    out, seen = [], set()
    for v in pick:
        k = repr(v)
        if k not in seen:
            seen.add(k)
            out.append(v)
    return out


def _check_launcher_option(name: str, v):
    """The default launcher's own keys (other launchers' keys are checked by Hydra when it starts them)."""
    if name == "backend" and v not in LAUNCHER_BACKENDS:
        raise SweepError(f"hydra.launcher.backend={v!r} unknown; allowed: {', '.join(LAUNCHER_BACKENDS)}")
    if name == "backend" and v == "fork":
        import multiprocessing
        if "fork" not in multiprocessing.get_all_start_methods():
            raise SweepError("hydra.launcher.backend=fork: this OS cannot fork processes; use hydra.launcher.backend=loky")
    if name == "n_jobs" and n_jobs_problem(v):  # more workers than this machine can run (runs.validate)
        raise SweepError(n_jobs_problem(v))
    if name in ("n_jobs", "chunk_size") and (isinstance(v, bool) or not isinstance(v, int) or v == 0
                                             or v < (1 if name == "chunk_size" else -1)):
        allowed = "an integer >= 1" if name == "chunk_size" else "an integer >= 1, or -1 (all cores)"
        raise SweepError(f"hydra.launcher.{name}={v!r} must be {allowed}")
    if name == "batch_size" and not (v == "auto" or (isinstance(v, int) and not isinstance(v, bool) and v >= 1)):
        raise SweepError(f"hydra.launcher.batch_size={v!r} must be an integer >= 1 or auto")
    if name == "progress" and v is not None and not isinstance(v, bool):
        raise SweepError(f"hydra.launcher.progress={v!r} must be true, false or null")
    if name == "job_timeout" and v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                                                    or not 0 < v < 1e9):
        raise SweepError(f"hydra.launcher.job_timeout={v!r} must be a number of seconds > 0, or null (no limit)")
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


FULL_CHECK = 1000
"""A sweep of at most this many jobs has every job composed and validated before anything starts; a larger one
has every pair of its axes' values validated (and is composed job by job as it runs)."""
_SAMPLE = 12
"""Values of a longer axis that the pairwise check takes (the first, the last and evenly spaced others; every
value of every axis is also checked on its own)."""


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


def _sample(values: list) -> list:
    if len(values) <= _SAMPLE:
        return values
    idx = sorted({round(k * (len(values) - 1) / (_SAMPLE - 1)) for k in range(_SAMPLE)})
    return [values[i] for i in idx]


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
        for o in parsed:
            _check_override(o)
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


"""The checks of one command-line override of a sweep (:func:`check_override`), before anything is composed: its
key known, each of its values typed and in range, the runner's and the pool launcher's own keys. Bad input raises
:class:`SweepError` (one line naming the key and the allowed values); :mod:`fpirhc.runs.prepare` runs these
checks on every override, then composes the jobs.
"""
from __future__ import annotations

import difflib

from . import hydra as _hydra
from . import config as _config
from .catalog import RECORD_LEVELS
from .config import ConfigError, SimulationConfig, apply_overrides, flatten
from .joblog import PROG
from .quoting import quote_hint
from .validate import n_jobs_problem

__all__ = ["SweepError", "check_override", "LAUNCHER_BACKENDS", "LONG_AXIS"]

_GROUPS = tuple(_config._GROUPS)  # the config groups (conf/<group>/*.yaml), as the schema has them
LAUNCHER_BACKENDS = ("fork", "loky", "threading", "dask")
"""``hydra.launcher.backend`` values of the default (pool) launcher."""


class SweepError(Exception):
    """Bad input: the message is one line naming the key and the allowed values."""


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


def check_override(o, remote: bool = False):
    """Check one parsed override's key and every value (one-line :class:`SweepError` on bad input); ``remote``:
    the jobs run on a dask scheduler's workers (``hydra.launcher.address``), not on this machine's."""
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
        _check_launcher_option(key[len("hydra.launcher."):], o.value(), remote)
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


_SAMPLE = 12
"""Values of a longer axis that the pairwise check takes (the first, the last and evenly spaced others; every
value of every axis is also checked on its own)."""


def _sample(values: list) -> list:
    if len(values) <= _SAMPLE:
        return values
    idx = sorted({round(k * (len(values) - 1) / (_SAMPLE - 1)) for k in range(_SAMPLE)})
    return [values[i] for i in idx]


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


def _check_launcher_option(name: str, v, remote: bool = False):
    """The default launcher's own keys (other launchers' keys are checked by Hydra when it starts them).
    ``remote`` (a dask scheduler's address given): ``n_jobs`` starts nothing here, so it is not capped at this
    machine (the cluster's own workers run the jobs; :func:`fpirhc.runs.pool.dispatch` sizes chunks for them)."""
    if name == "backend" and v not in LAUNCHER_BACKENDS:
        raise SweepError(f"hydra.launcher.backend={v!r} unknown; allowed: {', '.join(LAUNCHER_BACKENDS)}")
    if name == "backend" and v == "fork":
        import multiprocessing
        if "fork" not in multiprocessing.get_all_start_methods():
            raise SweepError("hydra.launcher.backend=fork: this OS cannot fork processes; use hydra.launcher.backend=loky")
    if name == "n_jobs" and not remote and n_jobs_problem(v):  # more workers than this machine can run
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

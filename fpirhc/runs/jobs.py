"""One sweep job: a validated config into the store (:func:`execute`); a chunk of them (:func:`execute_chunk`).

A job = a :class:`JobSpec` (picklable: the config ``prepare()`` composed and validated, its run id and the
runner options). :func:`execute` never raises: run id -> ``cached`` if the store already holds a complete
``ok`` result computed by this simulation code (unless ``force``), ``stale`` recompute if it was computed by
other code, else it takes the run's lock, simulates and writes steps, horizons and the runs row (status ok /
diverged / failed, with the traceback of a failure). It returns the outcome dict the sweep summary shows.

A chunk of jobs (a pool worker's, a chunked submitit array task's: :func:`fpirhc.runs.task.deferred_jobs`) runs
as one :func:`execute_chunk`: its runs are committed as batches, not one by one. The Hydra task around a job:
:mod:`fpirhc.runs.task`; its messages: :mod:`fpirhc.runs.joblog`.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import os
import time
import traceback
from dataclasses import dataclass
from typing import Optional

from .config import SimulationConfig
from .joblog import LOGGER, PROG, job_logging
from .joblog import route as _route
from .joblog import say as _say
from .store import Store, code_fingerprint, result_row

__all__ = ["JobSpec", "execute", "execute_chunk", "run_chunk_in_worker", "job_key", "cached_outcome", "job_logging",
           "LOGGER", "JOB_LOG", "store_failure", "RUNNING"]

JOB_LOG = "job.log"
"""The per-job log file of the pool launcher: ``<sweep dir>/<num>/job.log``."""
_GIT_ENV = "FPIRHC_GIT_COMMIT"
_PROGRESS_ENV = "FPIRHC_PROGRESS"


@dataclass
class JobSpec:
    """Everything one job needs, composed and validated before the sweep started."""

    num: int
    overrides: list
    config: SimulationConfig
    run_id: str
    store: str
    force: bool = False
    progress: Optional[bool] = None
    fail_at_horizon: Optional[int] = None
    log_file: Optional[str] = None
    git_commit: Optional[str] = None
    record: str = "full"
    record_every: int = 1
    job_timeout: Optional[float] = None
    combo: Optional[list] = None
    """The overrides Hydra launched the job with (to compose its config later, when ``config`` is None)."""

    @property
    def shown(self) -> str:
        return " ".join(self.overrides) or "(defaults)"


def _now():
    import pandas as pd
    return pd.Timestamp(_dt.datetime.now(_dt.timezone.utc))


def _metrics(summary: dict) -> str:
    keys = ("rms_error", "delay_q1", "grad_ratio_median")
    return " ".join(f"{k}={summary[k]:.4g}" for k in keys if isinstance(summary.get(k), float))


def _cached(spec: JobSpec, num_shown: str) -> dict:
    return {"num": spec.num, "overrides": spec.overrides, "status": "cached", "run_id": spec.run_id,
            "pid": os.getpid()}


def cached_outcome(spec: JobSpec, store: Optional[Store] = None, code: Optional[str] = None,
                   why: Optional[list] = None, max_age: float = None, decided: bool = False) -> Optional[dict]:
    """The ``cached`` outcome if the store already has a complete ok result of this code whose files verify
    and that recorded what the job asks to record (and not force); else None, and why the stored result
    (if any) is not reused is appended to ``why``. ``decided``: the caller has just checked exactly that
    (:meth:`~fpirhc.runs.store.Store.is_complete` with the same arguments): only the outcome is made."""
    if spec.force:
        return None
    store = store or Store(spec.store)
    complete, reason = (True, "") if decided else \
        store.check(spec.run_id, code or code_fingerprint(), spec.record, spec.record_every,
                    max_age=BULK_AGE if max_age is None else max_age)
    if not complete:
        if why is not None:
            why.append(reason)
        return None
    _say(f"job {spec.num} cached   {spec.shown}: run {spec.run_id} already has a complete ok result in "
         f"{store.path}, its files verified (force=true recomputes)", flush=False)
    return _cached(spec, spec.shown)


BULK_AGE = 1.0
"""Seconds a store listing serves the cached decisions of many jobs (the runs a job computes are re-checked
against a fresh listing once their locks are held, so a stale listing costs a recompute's check, never a result)."""
COMMIT_SECONDS = 5.0
"""A chunk commits what it has computed at least this often (a killed chunk loses at most this much)."""
COMMIT_RUNS = 256
"""... and at least every this many runs."""


def execute(spec: JobSpec) -> dict:
    """Run one job (see the module docstring). Never raises; returns its outcome dict."""
    return execute_chunk([spec])[0]


def execute_chunk(specs: list, store: Optional[Store] = None) -> list:
    """Run jobs of one store and commit them in batches; never raises; returns their outcome dicts in order.

    The jobs the store already holds are ``cached``; the others' locks are taken at once (those another live
    job holds: ``locked``); each job is simulated and its run queued; the queue is committed as one batch
    every :data:`COMMIT_SECONDS` or :data:`COMMIT_RUNS` and at the end. A batch that cannot be written makes
    its jobs ``failed`` (not stored), with the reason.
    """
    if not specs:
        return []
    t_start = time.time()
    outs: dict = {}
    saved_git = os.environ.get(_GIT_ENV)
    if specs[0].git_commit is not None:
        os.environ[_GIT_ENV] = specs[0].git_commit
    try:
        store = store or _store_of(specs[0].store)
        code = code_fingerprint()
        todo, why = [], {}
        store.catalog()  # one fresh listing for this chunk's checks (reads only the runs files new since the last)
        for s in specs:
            _route(s)
            reasons: list = []
            try:
                c = cached_outcome(s, store, code, reasons, max_age=3600.0)
            except Exception as e:  # noqa: BLE001 - an unreadable store: compute
                c, reasons = None, [f"store unreadable ({type(e).__name__})"]
            if c is not None:
                outs[s.num] = c
            else:
                todo.append(s)
                why[s.num] = reasons[0] if reasons else ""
        if todo:
            _run_locked(todo, store, code, why, outs)
    except Exception as e:  # noqa: BLE001 - a job never raises: the sweep goes on
        err, tb = f"{type(e).__name__}: {e}", traceback.format_exc()
        for s in specs:
            if s.num not in outs:
                outs[s.num] = _failed(s, err, tb)
                _say(f"job {s.num} failed   {s.shown}: {err} (not recorded in the store)\n{tb}", level=logging.ERROR)
    finally:
        if specs[0].git_commit is not None:
            if saved_git is None:
                os.environ.pop(_GIT_ENV, None)
            else:
                os.environ[_GIT_ENV] = saved_git
    result = [outs[s.num] for s in specs]
    # a one-job chunk's whole time (its checks, lock and commit) beside the job's own ``wall_time`` (its simulation):
    # the pool sizes chunks by the latter; costed with their commit, one-job chunks would stay one job each
    if len(specs) == 1:
        result[0]["chunk_time"] = time.time() - t_start
    return result


_STORES: dict = {}
"""{store path: Store} of this process: a worker keeps one catalog of each store across its chunks (refreshed
incrementally), instead of reading the whole runs table again for every chunk."""


def _store_of(path: str) -> Store:
    s = _STORES.get(path)
    if s is None:
        s = _STORES[path] = Store(path)
    return s


def _failed(spec: JobSpec, err: str, tb: str = "") -> dict:
    return {"num": spec.num, "overrides": spec.overrides, "status": "failed", "run_id": spec.run_id,
            "pid": os.getpid(), "error": err, "traceback": tb}


def _run_locked(todo: list, store: Store, code: str, why: dict, outs: dict):
    force = any(s.force for s in todo)
    with store.lock_many([s.run_id for s in todo], force=force) as refused:
        store.catalog()  # a fresh listing: what others committed before the locks were ours
        pending, waiting, last = [], [], time.time()
        for s in todo:
            _route(s)
            if s.run_id in refused:
                outs[s.num] = {"num": s.num, "overrides": s.overrides, "status": "locked", "run_id": s.run_id,
                               "pid": os.getpid(), "error": refused[s.run_id], "wall_time": 0.0}
                _say(f"job {s.num} skipped  {s.shown}: {refused[s.run_id]}")
                continue
            if not s.force and any(p.run_id == s.run_id for p in pending):
                outs[s.num] = {**_cached(s, s.shown), "wall_time": 0.0}  # a duplicate config in this chunk
                continue
            if not s.force and store.is_complete(s.run_id, code, s.record, s.record_every, max_age=3600.0):
                outs[s.num] = {**_cached(s, s.shown), "wall_time": 0.0}
                _say(f"job {s.num} cached   {s.shown}: run {s.run_id} completed by another job meanwhile")
                continue
            if why.get(s.num):
                _say(f"job {s.num} stale    {s.shown}: run {s.run_id} in the store: {why[s.num]}; recomputing")
            outcome, item = _compute(s)
            _mark(None)
            outs[s.num] = outcome
            if outcome["status"] == "failed" and _has_result(store, s.run_id):
                _say(f"job {s.num} failed   {s.shown}: the stored result of run {s.run_id} is kept (a failed "
                     f"recompute does not replace it; the runs row has no traceback, here it is)\n"
                     f"{outcome.get('traceback', '')}", level=logging.ERROR)
                continue
            pending.append(item)
            waiting.append(s)
            if len(pending) >= COMMIT_RUNS or time.time() - last >= COMMIT_SECONDS:
                _commit(store, pending, waiting, outs)
                pending, waiting, last = [], [], time.time()
        _commit(store, pending, waiting, outs)


def _has_result(store: Store, rid: str) -> bool:
    """The store's newest row of ``rid`` is a result (ok or diverged), which a failed recompute must not hide."""
    row = store.catalog().get(rid)
    return bool(row) and row.get("status") in ("ok", "diverged")


def _commit(store: Store, pending: list, waiting: list, outs: dict):
    if not pending:
        return
    try:
        store.write_batch(pending)
    except Exception as e:  # noqa: BLE001 - e.g. a full disk: the runs are not stored, say so
        err = f"{type(e).__name__}: {e}"
        for s in waiting:
            _route(s)
            outs[s.num] = {**outs[s.num], "status": "failed", "error": f"not stored: {err}"}
            _say(f"job {s.num} failed   {s.shown}: its result could not be stored: {err}", level=logging.ERROR)


def _decimate(columns, every: int):
    if every <= 1 or columns is None:
        return columns
    if isinstance(columns, dict):
        return {k: v[::every] for k, v in columns.items()}
    return columns.iloc[::every].reset_index(drop=True)


RUNNING: dict = {"dir": None}
"""In a fork-pool worker: the folder where it notes the job it is computing (``<dir>/<pid>``: ``num start``), so
that the driver knows which job a dead worker took with it and can stop one past ``job_timeout``."""


def _mark(num: Optional[int]) -> None:
    d = RUNNING["dir"]
    if d is None:
        return
    with contextlib.suppress(OSError):
        with open(os.path.join(d, str(os.getpid())), "w") as f:
            f.write("" if num is None else f"{num} {time.time()}")


def store_failure(spec: JobSpec, error: str, seconds: float) -> bool:
    """Record ``spec``'s run as ``failed`` with ``error`` (a job its worker did not survive: the driver writes it),
    unless the store holds a result of it (which a failed recompute never hides); True if written."""
    from .batch import BatchItem

    store = _store_of(spec.store)
    try:
        with store.lock_many([spec.run_id], force=False) as refused:
            if refused or _has_result(store, spec.run_id):
                return False
            import pandas as pd

            now = _now()
            row = result_row(spec.config, None, status="failed", error=error, traceback="", finished=now,
                             started=now - pd.Timedelta(seconds=seconds), overrides=spec.overrides)
            store.write_batch([BatchItem(spec.run_id, {**row, "record": spec.record,
                                                       "record_every": int(spec.record_every)})])
            return True
    except Exception:  # noqa: BLE001 - reported as failed all the same
        return False


def _compute(spec: JobSpec):
    """Simulate one job: ``(outcome, BatchItem to commit)``; a failure is a ``failed`` row with its traceback."""
    from .batch import BatchItem
    from .progress import HorizonBar
    from .simulate import simulate_config

    num, shown, sim, rid = spec.num, spec.shown, spec.config, spec.run_id
    started = _now()
    _mark(num)
    _say(f"job {num} start    {shown} (run {rid}, pid {os.getpid()})")
    bar = HorizonBar(f"[{PROG}] job {num}") if spec.progress else None
    t0 = time.time()
    level = {"record": spec.record, "record_every": int(spec.record_every)}
    out = {"num": num, "overrides": spec.overrides, "run_id": rid, "pid": os.getpid()}
    try:
        if spec.fail_at_horizon is not None and sim.horizon == int(spec.fail_at_horizon):
            raise RuntimeError(f"forced failure (test-only fail_at_horizon={spec.fail_at_horizon})")
        result = simulate_config(sim, progress=bar)
    except Exception as e:  # noqa: BLE001
        tb = traceback.format_exc()
        err = f"{type(e).__name__}: {e}"
        row = result_row(sim, None, status="failed", error=err, traceback=tb, started=started, finished=_now(),
                         overrides=spec.overrides)
        _say(f"job {num} failed   {shown}: {err} (traceback in the runs row; wall {time.time() - t0:.2f}s)")
        return {**out, "status": "failed", "error": err, "traceback": tb, "wall_time": time.time() - t0}, \
            BatchItem(rid, {**row, **level})
    status = result.status.value
    row = result_row(sim, result, status=status, error=result.message, started=started, finished=_now(),
                     overrides=spec.overrides)
    row["loop_seconds"] = float(result.loop_time)
    steps = _decimate(result.step_columns, spec.record_every) if spec.record == "full" else None
    horizons = result.horizon_columns if spec.record in ("full", "horizons") else None
    s = result.summary
    msg = f": {result.message}" if result.message else ""
    wall = time.time() - t0
    _say(f"job {num} {status:<8} {shown} {_metrics(s)} wall {wall:.2f}s{msg}")
    return {**out, "status": status, "rms_error": s.get("rms_error"), "error": result.message, "wall_time": wall,
            "compute": float(result.loop_time)}, BatchItem(rid, {**row, **level}, steps, horizons)


def job_key(num: int, overrides) -> tuple:
    """How the driver and the pool launcher name a job: its number and its task overrides (no hydra/store)."""
    return (num,) + tuple(o for o in overrides if not o.startswith(("hydra.", "hydra/", "store=")))


# --------------------------------------------------------------------------------------------- pool workers
def run_chunk_in_worker(specs: list) -> list:
    """:func:`execute_chunk` in a pool worker, each job's messages to stdout and to its log file."""
    with job_logging(specs[0].log_file if specs else None):
        return execute_chunk(specs)


def warm_worker(config: Optional[SimulationConfig] = None) -> int:
    """Pool warm-up: import the simulation code and load its compiled kernels (a few steps of ``config``)."""
    import warnings

    from .config import apply_overrides
    from .simulate import simulate_config

    if config is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with contextlib.suppress(Exception):
                short = apply_overrides(config, {"T": 2 * config.dt * max(config.horizon - 2, 1)})
                simulate_config(short)
    return os.getpid()

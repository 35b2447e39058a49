"""One sweep job: a validated config into the store (:func:`execute`), and the Hydra task around it (:func:`run_job`).

A job = a :class:`JobSpec` (picklable: the config ``prepare()`` composed and validated, its run id and the
runner options). :func:`execute` never raises: run id -> ``cached`` if the store already holds a complete
``ok`` result computed by this simulation code (unless ``force``), ``stale`` recompute if it was computed by
other code, else it takes the run's lock, simulates and writes steps, horizons and the runs row (status ok /
diverged / failed, with the traceback of a failure). It returns the outcome dict the sweep summary shows.

Messages go through :mod:`logging` (logger ``fpirhc.sweep``): under Hydra's own launchers (serial,
submitit, Slurm) they reach Hydra's job logging (console and ``<job dir>/<job name>.log``); under the
default pool launcher :func:`job_logging` sends them to stdout and to ``<sweep dir>/<num>/job.log``.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import os
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from .config import SimulationConfig
from .store import LockHeld, Store, code_fingerprint, result_row, run_id

__all__ = ["JobSpec", "execute", "run_job", "job_key", "cached_outcome", "job_logging", "LOGGER", "OUTCOME_FILE", "JOB_LOG"]

PROG = "fpirhc.sweep"
LOGGER = logging.getLogger(PROG)
OUTCOME_FILE = "fpirhc_job.json"
"""Written by :func:`run_job` (Hydra's launchers) into the job's folder; the driver collects them."""
JOB_LOG = "job.log"
"""The per-job log file of the pool launcher: ``<sweep dir>/<num>/job.log``."""
CONSOLE_FORMAT = f"[{PROG}] %(message)s"
FILE_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"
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

    @property
    def shown(self) -> str:
        return " ".join(self.overrides) or "(defaults)"


_ACTIVE: dict = {}
_ACTIVE_LOCK = threading.Lock()


@contextlib.contextmanager
def job_logging(log_file: Optional[str] = None, console=True):
    """Route ``fpirhc.sweep`` messages to stdout (``[fpirhc.sweep] msg``) and ``log_file`` while inside.

    The logger stops propagating meanwhile (the launching process's root logger is Hydra's, with its own
    ``[HYDRA]`` format); everything is restored on exit. The handlers take only this thread's records, so
    jobs running in threads (``backend=threading``) each keep their own log.
    """
    me = threading.get_ident()
    handlers = []
    if console:
        h = logging.StreamHandler(sys.stdout)
        h.setFormatter(logging.Formatter(CONSOLE_FORMAT))
        handlers.append(h)
    if log_file:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        h = logging.FileHandler(log_file)
        h.setFormatter(logging.Formatter(FILE_FORMAT))
        handlers.append(h)
    with _ACTIVE_LOCK:
        if not _ACTIVE:
            _ACTIVE["saved"] = LOGGER.propagate, LOGGER.level
            LOGGER.propagate, LOGGER.level = False, logging.INFO
        _ACTIVE["n"] = _ACTIVE.get("n", 0) + 1
        for h in handlers:
            h.addFilter(lambda record: record.thread == me)
            LOGGER.addHandler(h)
    try:
        yield LOGGER
    finally:
        with _ACTIVE_LOCK:
            for h in handlers:
                LOGGER.removeHandler(h)
                with contextlib.suppress(Exception):
                    h.flush()
                    h.close()
            _ACTIVE["n"] -= 1
            if not _ACTIVE["n"]:
                LOGGER.propagate, LOGGER.level = _ACTIVE.pop("saved")
                _ACTIVE.clear()


def _say(msg: str, *args, level=logging.INFO):
    LOGGER.log(level, msg, *args)
    for h in LOGGER.handlers:
        with contextlib.suppress(Exception):
            h.flush()


def _now():
    import pandas as pd
    return pd.Timestamp(_dt.datetime.now(_dt.timezone.utc))


def _metrics(summary: dict) -> str:
    keys = ("rms_error", "delay_q1", "grad_ratio_median")
    return " ".join(f"{k}={summary[k]:.4g}" for k in keys if isinstance(summary.get(k), float))


def cached_outcome(spec: JobSpec, store: Optional[Store] = None, code: Optional[str] = None,
                   why: Optional[list] = None) -> Optional[dict]:
    """The ``cached`` outcome if the store already has a complete ok result of this code whose files verify
    (and not force); else None, and why the stored result (if any) is not reused is appended to ``why``."""
    if spec.force:
        return None
    store = store or Store(spec.store)
    complete, reason = store.check(spec.run_id, code or code_fingerprint())
    if not complete:
        if why is not None:
            why.append(reason)
        return None
    _say(f"job {spec.num} cached   {spec.shown}: run {spec.run_id} already has a complete ok result in "
         f"{store.path}, its files verified (force=true recomputes)")
    return {"num": spec.num, "overrides": spec.overrides, "status": "cached", "run_id": spec.run_id,
            "pid": os.getpid()}


def execute(spec: JobSpec) -> dict:
    """Run one job (see the module docstring). Never raises; returns its outcome dict."""
    t0 = time.time()
    saved_git = os.environ.get(_GIT_ENV)
    if spec.git_commit is not None:
        os.environ[_GIT_ENV] = spec.git_commit
    outcome = {"num": spec.num, "overrides": spec.overrides, "status": "failed", "run_id": spec.run_id,
               "pid": os.getpid()}
    try:
        store = Store(spec.store)
        code = code_fingerprint()
        why: list = []
        cached = cached_outcome(spec, store, code, why)
        if cached is not None:
            outcome = cached
        else:
            if why and why[0]:
                _say(f"job {spec.num} stale    {spec.shown}: run {spec.run_id} in the store: {why[0]}; recomputing")
            with store.lock(spec.run_id, force=spec.force):
                if not spec.force and store.is_complete(spec.run_id, code):
                    outcome["status"] = "cached"
                    _say(f"job {spec.num} cached   {spec.shown}: run {spec.run_id} completed by another job "
                         f"meanwhile")
                else:
                    outcome.update(_compute(spec, store))
    except LockHeld as e:
        outcome.update(status="locked", error=str(e))
        _say(f"job {spec.num} skipped  {spec.shown}: {e}")
    except Exception as e:  # noqa: BLE001 - a job never raises: the sweep goes on
        outcome.update(status="failed", error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
        _say(f"job {spec.num} failed   {spec.shown}: {type(e).__name__}: {e} (not recorded in the store)\n"
             f"{outcome['traceback']}", level=logging.ERROR)
    finally:
        if spec.git_commit is not None:
            if saved_git is None:
                os.environ.pop(_GIT_ENV, None)
            else:
                os.environ[_GIT_ENV] = saved_git
    outcome["wall_time"] = time.time() - t0
    return outcome


def _compute(spec: JobSpec, store: Store) -> dict:
    from .progress import HorizonBar
    from .simulate import simulate_config

    num, shown, sim, rid = spec.num, spec.shown, spec.config, spec.run_id
    started = _now()
    _say(f"job {num} start    {shown} (run {rid}, pid {os.getpid()})")
    bar = HorizonBar(f"[{PROG}] job {num}") if spec.progress else None
    t0 = time.time()
    try:
        if spec.fail_at_horizon is not None and sim.horizon == int(spec.fail_at_horizon):
            raise RuntimeError(f"forced failure (test-only fail_at_horizon={spec.fail_at_horizon})")
        result = simulate_config(sim, progress=bar)
    except Exception as e:  # noqa: BLE001
        tb = traceback.format_exc()
        err = f"{type(e).__name__}: {e}"
        store.write(rid, result_row(sim, None, status="failed", error=err, traceback=tb, started=started,
                                    finished=_now(), overrides=spec.overrides))
        _say(f"job {num} failed   {shown}: {err} (traceback in the runs row; wall {time.time() - t0:.2f}s)")
        return {"status": "failed", "error": err}
    status = result.status.value
    store.write(rid, result_row(sim, result, status=status, error=result.message, started=started,
                                finished=_now(), overrides=spec.overrides), result.steps, result.horizons)
    s = result.summary
    msg = f": {result.message}" if result.message else ""
    _say(f"job {num} {status:<8} {shown} {_metrics(s)} wall {time.time() - t0:.2f}s{msg}")
    return {"status": status, "rms_error": s.get("rms_error"), "error": result.message}


def job_key(num: int, overrides) -> tuple:
    """How the driver and the pool launcher name a job: its number and its task overrides (no hydra/store)."""
    return (num,) + tuple(o for o in overrides if not o.startswith(("hydra.", "hydra/", "store=")))


# --------------------------------------------------------------------------------------------- Hydra task
def _job_context():
    try:
        from hydra.core.hydra_config import HydraConfig
        hc = HydraConfig.get()
        task = [o for o in hc.overrides.task if not o.startswith(("store=", "force="))]
        return int(hc.job.num), task, Path(hc.runtime.output_dir)
    except Exception:  # noqa: BLE001 - called outside Hydra
        return 0, [], None


def run_job(cfg) -> str:
    """Hydra task (serial, submitit and Slurm launchers): compose-side glue around :func:`execute`.

    Writes the outcome to ``<job dir>/fpirhc_job.json`` for the driver. Never raises; returns the status.
    """
    from . import hydra as _hydra

    num, overrides, outdir = _job_context()
    try:
        opts = _hydra.runner_options(cfg)
        sim = _hydra.job_config(cfg)
        progress = opts.get("progress")
        if progress is None:
            progress = os.environ.get(_PROGRESS_ENV) == "1"
        spec = JobSpec(num, overrides, sim, run_id(sim), str(opts["store"]), bool(opts["force"]), progress,
                       opts.get("fail_at_horizon"))
        outcome = execute(spec)
    except Exception as e:  # noqa: BLE001 - e.g. a config that does not compose into a SimulationConfig
        outcome = {"num": num, "overrides": overrides, "status": "failed", "run_id": None, "pid": os.getpid(),
                   "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(), "wall_time": 0.0}
        _say(f"job {num} failed   {' '.join(overrides)}: {outcome['error']}", level=logging.ERROR)
    if outdir is not None:
        write_outcome(outdir, outcome)
    return str(outcome["status"])


def write_outcome(outdir: Path, outcome: dict):
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        tmp = outdir / f".{OUTCOME_FILE}.tmp"
        tmp.write_text(json.dumps(outcome, default=str))
        os.replace(tmp, outdir / OUTCOME_FILE)
    except OSError:
        pass


# --------------------------------------------------------------------------------------------- pool workers
def run_in_worker(spec: JobSpec) -> dict:
    """:func:`execute` in a pool worker, its messages to stdout and to the job's log file."""
    with job_logging(spec.log_file):
        return execute(spec)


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

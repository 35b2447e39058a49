"""The Hydra task of ``python -m fpirhc.sweep`` under Hydra's own launchers (serial, submitit, Slurm):
:func:`run_job` composes the job's spec from Hydra's config and runs it (:func:`fpirhc.runs.jobs.execute`),
writing its outcome to ``<job dir>/fpirhc_job.json`` for the driver; in a chunk task (:func:`deferred_jobs`) it
only queues the job, and the task's jobs then run as one chunk.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import traceback
from pathlib import Path

from .joblog import say as _say

__all__ = ["run_job", "deferred_jobs", "QUEUED", "OUTCOME_FILE", "write_outcome"]

OUTCOME_FILE = "fpirhc_job.json"
"""Written by :func:`run_job` (Hydra's launchers) into the job's folder; the driver collects them."""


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
    from .jobs import JOB_LOG, JobSpec, _PROGRESS_ENV, execute
    from .store import run_id

    num, overrides, outdir = _job_context()
    try:
        opts = _hydra.runner_options(cfg)
        sim = _hydra.job_config(cfg)
        progress = opts.get("progress")
        if progress is None:
            progress = os.environ.get(_PROGRESS_ENV) == "1"
        spec = JobSpec(num, overrides, sim, run_id(sim), str(opts["store"]), bool(opts["force"]), progress,
                       opts.get("fail_at_horizon"), record=opts.get("record") or "full",
                       record_every=int(opts.get("record_every") or 1))
        queue = _DEFERRED.get("jobs")
        if queue is not None:  # in a chunk task: the job runs with the chunk's others (deferred_jobs)
            spec.log_file = str(outdir / JOB_LOG) if outdir is not None else None
            queue.append((spec, outdir))
            return QUEUED
        outcome = execute(spec)
    except Exception as e:  # noqa: BLE001 - e.g. a config that does not compose into a SimulationConfig
        outcome = {"num": num, "overrides": overrides, "status": "failed", "run_id": None, "pid": os.getpid(),
                   "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(), "wall_time": 0.0}
        _say(f"job {num} failed   {' '.join(overrides)}: {outcome['error']}", level=logging.ERROR)
    if outdir is not None:
        write_outcome(outdir, outcome)
    return str(outcome["status"])


QUEUED = "queued"
""":func:`run_job`'s return inside :func:`deferred_jobs` (the job's status once the chunk has run)."""
_DEFERRED: dict = {}


@contextlib.contextmanager
def deferred_jobs():
    """A chunk task (one array task of the chunked submitit launchers): inside, :func:`run_job` only composes
    and queues its job; on exit the queued jobs run as chunks of one store each (:func:`execute_chunk`: their
    runs committed as batches, one lock take for all), each job's outcome file is written, and the dict
    yielded is filled with ``{num: outcome}``. The jobs queued before an exception still run."""
    done: dict = {}
    queue = _DEFERRED["jobs"] = []
    try:
        yield done
    finally:
        _DEFERRED.pop("jobs", None)
        # the sweep's machinery (the store, pandas, the kernels) is loaded only by a task that queued fpirhc's jobs:
        # an array task of another Hydra app runs its jobs without it
        if queue:
            from .jobs import execute_chunk, job_logging
        by_store: dict = {}
        for spec, outdir in queue:
            by_store.setdefault(spec.store, []).append((spec, outdir))
        for items in by_store.values():
            specs = [sp for sp, _ in items]
            with job_logging(specs[0].log_file):
                outs = execute_chunk(specs)
            for (spec, outdir), o in zip(items, outs):
                done[spec.num] = o
                if outdir is not None:
                    write_outcome(outdir, o)


def write_outcome(outdir: Path, outcome: dict):
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        tmp = outdir / f".{OUTCOME_FILE}.tmp"
        tmp.write_text(json.dumps(outcome, default=str))
        os.replace(tmp, outdir / OUTCOME_FILE)
    except OSError:
        pass

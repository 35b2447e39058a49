"""The default launcher's work (``hydra_plugins.fpirhc_launcher.PoolLauncher`` calls :func:`launch`).

The sweep driver (:mod:`fpirhc.runs.sweep`) has validated the sweep's axes and hands the launcher a job
factory (:func:`prepared`): ``factory(num, overrides)`` composes one job's :class:`~fpirhc.runs.jobs.JobSpec`
(fast: :class:`fpirhc.runs.compose.Composer`), and the launcher calls it lazily, as the workers need jobs, so
the first job of a 100,000-job sweep starts at once and the driver never holds them all. In the launching
process, :func:`run_specs` then

1. reports the jobs the store already holds (``cached``) without starting anything (one read of the store's
   runs table: :class:`~fpirhc.runs.catalog.Catalog`);
2. runs the others on a persistent pool in chunks (:mod:`fpirhc.runs.pool`: each chunk computes its jobs and
   commits them as one batch), longest first when the sweep is small enough to sort (by a previous wall
   time of the same run id in the store, when there is one): ``backend=fork`` (default where the OS can
   fork: workers forked from the launching process after it loaded the compiled kernels), ``loky``,
   ``threading`` or ``dask``; a single job to compute, or ``n_jobs=1``, runs in the launching process;
3. draws a sweep-level progress bar on stderr as chunks come back.

No job folder gets a ``.hydra``. Each job's messages go to stdout and to ``<sweep dir>/<num>/job.log``; a
sweep of more than :data:`PER_JOB_LOGS` jobs logs a chunk of jobs to one file, ``<sweep dir>/logs/<num>.log``
(the chunk's first job), instead of making a folder per job.
"""
from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence

from . import pool as _pool
from .jobs import BULK_AGE, JOB_LOG, JobSpec, cached_outcome, job_key
from .joblog import LOGGER, job_logging
from .joblog import route as _route
from .store import Store, code_fingerprint

__all__ = ["launch", "prepared", "is_prepared", "run_specs", "warm_up", "fork_early", "shutdown", "outcomes",
           "DEFAULTS", "PER_JOB_LOGS", "SORT_LIMIT"]

DEFAULTS = dict(n_jobs=2, backend="fork", address=None, batch_size=1, progress=None, job_timeout=None)
"""The launcher's keys and defaults (``conf/hydra/launcher/parallel.yaml`` sets the same)."""
PER_JOB_LOGS = 1000
"""A sweep of at most this many jobs gets a log file per job; a larger one, a log file per chunk."""
SORT_LIMIT = 20000
"""Jobs to compute, at most, that are sorted longest first (a larger sweep streams in its own order)."""

_STATE: dict = {"factory": None, "outcomes": {}, "warm": None}


@contextlib.contextmanager
def prepared(factory: Optional[Callable] = None):
    """Hand a job factory (``factory(num, overrides) -> JobSpec``, or a dict ``{job_key: JobSpec}``) to the
    launcher for the duration of a sweep; yields the outcomes dict it fills (``{num: outcome}``)."""
    if isinstance(factory, dict):
        specs = dict(factory)
        factory = (lambda num, overrides: specs.get(job_key(num, overrides))) if specs else None
    _STATE["factory"], _STATE["outcomes"] = factory, {}
    try:
        yield _STATE["outcomes"]
    finally:
        _STATE["factory"] = None
        warm, _STATE["warm"] = _STATE["warm"], None
        if warm is not None:
            warm.join()


def is_prepared(batch) -> bool:
    """True if the driver handed over a factory for this sweep (its jobs are composed and validated there)."""
    return _STATE["factory"] is not None


def outcomes() -> dict:
    """``{job num: outcome}`` of the jobs the pool launcher ran in the current :func:`prepared` block."""
    return _STATE["outcomes"]


# --------------------------------------------------------------------------------------------- warm-up
def warm_up(n_jobs: int, config=None):
    """Start the persistent loky pool in the background (workers import fpirhc and load the kernels).

    Called by the driver as soon as it knows at least two jobs will be computed, so the workers start
    while Hydra sets itself up. :func:`run_specs` waits for it before using the pool.
    """
    if _STATE["warm"] is not None or _pool.pool_size(n_jobs) < 2:
        return

    def _go():
        from joblib import Parallel, delayed

        from .jobs import warm_worker
        try:
            Parallel(n_jobs=n_jobs, backend="loky")(delayed(warm_worker)(config) for _ in range(_pool.pool_size(n_jobs)))
        except Exception:  # noqa: BLE001 - only a head start; the sweep itself reports real failures
            pass

    t = threading.Thread(target=_go, name="fpirhc-pool-warm-up", daemon=True)
    t.start()
    _STATE["warm"] = t


def fork_early(n_jobs: int, config=None):
    """Fork the pool's workers now and have each load the kernels (a few steps of ``config``) while the
    driver sets up Hydra; the jobs then queue behind that warm-up. For a machine whose kernel cache is
    written (otherwise the driver compiles first, once: :func:`fpirhc.runs.warm.warm_kernels`)."""
    from threadpoolctl import threadpool_limits

    from .jobs import warm_worker

    if _pool.has_fork_pool() or _pool.pool_size(n_jobs) < 2:
        return
    with threadpool_limits(1):
        pool = _pool.fork_pool(_pool.pool_size(n_jobs))
        for _ in range(_pool.pool_size(n_jobs)):
            pool.submit(warm_worker, config)
        _pool.FORKED.add(pool)


def shutdown():
    """Stop the persistent pool's idle workers (fork or loky, if this process started one)."""
    import sys

    _pool.shutdown_fork()
    reusable = sys.modules.get("joblib.externals.loky.reusable_executor")
    executor = getattr(reusable, "_executor", None)
    if executor is not None:
        with contextlib.suppress(Exception):
            executor.shutdown(wait=True, kill_workers=True)


# --------------------------------------------------------------------------------------------- running jobs
def _estimator(store: Store) -> Callable:
    """``estimate(spec)``: wall seconds of a previous computation of the run (any status), if the store had one
    when the sweep started (the catalog is not refreshed for it: the workers' new batches say nothing of the
    jobs still to run, and reading them per estimate cost the driver milliseconds per job). The rows are not
    copied: a row becomes a dict only when a job to run asks for it (one new job into 100,000 runs)."""
    rows = store.catalog(max_age=BULK_AGE).rows

    def estimate(spec) -> Optional[float]:
        row = rows.get(spec.run_id)
        try:
            return float((row["finished"] - row["started"]).total_seconds()) if row else None
        except Exception:  # noqa: BLE001 - an old row without times
            return None
    return estimate


def run_specs(specs: Iterable[JobSpec], n_jobs: int = 2, backend: str = "fork", address: Optional[str] = None,
              batch_size=1, progress: Optional[bool] = None, out: Optional[dict] = None,
              total: Optional[int] = None, stores: Optional[dict] = None,
              job_timeout: Optional[float] = None) -> dict:
    """Run jobs (steps 1-3 of the module docstring); returns ``{num: outcome}`` (``out``, filled as jobs end).

    ``specs`` may be a lazy iterable (``total`` jobs, for the progress bar); a spec without its config is one
    the launcher found complete (its cached decision is taken there, once). Never raises for a job. If the
    pool itself breaks (a dask scheduler unreachable) the error is logged and the jobs without an outcome
    are left out: the sweep reports them ``lost``.
    """
    from .jobs import run_chunk_in_worker
    from .progress import SweepBar

    out = {} if out is None else out
    if total is None and hasattr(specs, "__len__"):
        total = len(specs)
    code = code_fingerprint()
    stores = {} if stores is None else stores
    if progress is None:
        progress = total is None or total > 1
    bar = SweepBar(total, "[fpirhc.sweep] sweep") if progress and total else None
    state = {"todo": 0, "cached": 0}

    def uncached():
        for s in specs:
            store = stores.setdefault(s.store, Store(s.store))
            _route(s)
            # a spec without its config: the launcher's light path found the store holding it (decided there)
            c = cached_outcome(s, store, code, decided=s.config is None)
            if c is not None:
                out[s.num] = {**c, "wall_time": 0.0}
                state["cached"] += 1
                if bar:
                    bar.skip("cached")
                continue
            state["todo"] += 1
            yield s

    # the launching thread's messages (the cached jobs', each to its job's log) in one logging block
    logs = job_logging()
    todo = uncached()
    remaining = None
    estimate = None
    if total is not None and total <= SORT_LIMIT:
        with job_logging():
            todo = list(todo)
        remaining = len(todo)
        if todo:
            estimate = _estimator(stores[todo[0].store])
            est = {s.num: estimate(s) for s in todo}
            todo.sort(key=lambda s: (est[s.num] is not None, -(est[s.num] or 0.0)))  # unknown first, then longest
        if len(todo) <= 1 and backend != "dask":
            n_jobs = 1
        todo = _drain(todo)
    warm = _STATE["warm"]
    if warm is not None and backend == "loky":
        warm.join()
    chunker = _pool.Chunker(_pool.pool_size(n_jobs), remaining, estimate)
    try:
        try:
            logs.__enter__()
            if job_timeout and backend != "fork":
                with job_logging():
                    LOGGER.warning(f"hydra.launcher.job_timeout applies to the fork pool only; ignored on {backend}")
                job_timeout = None
            for chunk, outs in _pool.dispatch(todo, n_jobs, backend, run_chunk_in_worker, chunker, address,
                                              batch_size, job_timeout):
                if outs is not None and any(o.get("timeout") for o in outs):
                    _timed_out(chunk, outs)
                if outs is None:  # lost twice with a dead worker
                    with job_logging():
                        LOGGER.error(f"a worker died twice running jobs {', '.join(str(s.num) for s in chunk)}: "
                                     f"they are lost (not stored)")
                    continue
                for o in outs:
                    out[o["num"]] = o
                    if bar:
                        bar.update(o["status"])
        except Exception as e:  # noqa: BLE001 - the pool, not a job: the rest is reported lost
            with job_logging():
                LOGGER.error(f"the {backend} pool failed after {len(out)} jobs: {type(e).__name__}: {e}")
    finally:
        logs.__exit__(None, None, None)
        if bar:
            bar.close()
    return out


def _drain(specs: list):
    """The sorted specs in order, each let go once handed out (the list held every job's config to the end)."""
    specs.reverse()
    while specs:
        yield specs.pop()


def _timed_out(chunk: list, outs: list) -> None:
    """Jobs whose worker was killed past ``job_timeout``: each stored as ``failed`` with the reason (its lock,
    left by the dead worker, is taken over and released), and said."""
    from .jobs import store_failure

    specs = {s.num: s for s in chunk}
    for o in outs:
        s = specs.get(o["num"])
        if not o.get("timeout") or s is None:
            continue
        stored = store_failure(s, o["error"], float(o.get("wall_time") or 0.0))
        with job_logging(s.log_file):
            LOGGER.error(f"job {s.num} failed   {s.shown}: {o['error']}"
                         f"{'' if stored else ' (not stored: the store holds a result of it, kept)'}")


# --------------------------------------------------------------------------------------------- Hydra side
def _compose_spec(launcher, num: int, overrides: list) -> JobSpec:
    """A job the driver did not hand over: composed here, once (as Hydra's basic launcher would)."""
    from . import hydra as _hydra
    from .store import resolve_store, run_id

    from omegaconf import open_dict

    cfg = launcher.hydra_context.config_loader.load_sweep_config(launcher.config, list(overrides))
    with open_dict(cfg):
        cfg.pop("hydra", None)  # the job's own keys only (its hydra node has interpolations on job.num)
    opts = _hydra.runner_options(cfg)
    sim = _hydra.job_config(cfg)
    shown = [o for o in overrides if not o.startswith(("hydra.", "hydra/", "store=", "force="))]
    return JobSpec(num, shown, sim, run_id(sim), str(resolve_store(opts["store"])), bool(opts["force"]),
                   opts.get("progress"), opts.get("fail_at_horizon"), record=opts.get("record") or "full",
                   record_every=int(opts.get("record_every") or 1))


def _log_file(sweep_dir: Path, num: int, total: int, chunk_first: Optional[int] = None) -> str:
    if total <= PER_JOB_LOGS:
        return os.path.join(sweep_dir, str(num), JOB_LOG)
    return os.path.join(sweep_dir, "logs", f"{num - num % 100}.log")  # str joins: one per job of 100,000


def launch(launcher, job_overrides: Sequence[Sequence[str]], initial_job_idx: int):
    """``Launcher.launch`` of the pool launcher: one ``JobReturn`` per job, its status as return value (its
    objective value during a search: :func:`fpirhc.runs.tune.return_values`)."""
    from hydra.core.utils import JobReturn, JobStatus

    sweep_dir = Path(str(launcher.config.hydra.sweep.dir))
    factory = _STATE["factory"]
    total = len(job_overrides)

    light = getattr(factory, "light", None)
    stores: dict = {}
    code = code_fingerprint()

    def complete(spec) -> bool:  # the store has it: the job needs no config built (the cached rerun)
        store = stores.setdefault(spec.store, Store(spec.store))
        return not spec.force and store.is_complete(spec.run_id, code, spec.record, spec.record_every,
                                                    max_age=BULK_AGE)

    nonempty: dict = {}

    def has_runs(path: str) -> bool:  # a store empty when the sweep started: no job of it is cached (but a
        if path not in nonempty:      # job found complete later is, by the worker's check under its lock)
            nonempty[path] = bool(stores.setdefault(path, Store(path)).catalog(max_age=BULK_AGE).rows)
        return nonempty[path]

    def specs():
        from .joblog import LOGGER

        for i, overrides in enumerate(job_overrides):
            num = initial_job_idx + i
            try:
                spec = light(num, overrides, complete, has_runs) if light is not None else None
                if spec is None and factory is not None:
                    spec = factory(num, overrides)
                if spec is None:
                    spec = _compose_spec(launcher, num, overrides)
            except Exception as e:  # noqa: BLE001 - a combination the up-front checks could not see: this job fails
                err = " ".join(f"invalid config: {type(e).__name__}: {e}".split())
                _STATE["outcomes"][num] = {"num": num, "overrides": list(overrides), "status": "failed",
                                           "run_id": None, "error": err, "wall_time": 0.0}
                with job_logging():
                    LOGGER.error(f"job {num} failed   {' '.join(overrides)}: {err} (nothing run or stored)")
                continue
            spec.log_file = _log_file(sweep_dir, num, total)
            yield spec

    opts = {k: launcher.params.get(k, v) for k, v in DEFAULTS.items()}
    single = total == 1 and initial_job_idx == 0
    done = run_specs(specs(), n_jobs=int(opts["n_jobs"]), backend=str(opts["backend"]), address=opts["address"],
                     batch_size=opts["batch_size"], progress=opts["progress"] if not single else False,
                     out=_STATE["outcomes"], total=total, stores=stores,
                     job_timeout=opts.get("job_timeout"))
    from .tune import return_values

    # the status of each job; during a search (hydra/sweeper=optuna) its objective value, read from its runs row
    nums = [initial_job_idx + i for i in range(total)]
    values = return_values([done.get(n, {"num": n, "overrides": list(o)}) for n, o in zip(nums, job_overrides)])
    return [JobReturn(overrides=list(o), working_dir=str(sweep_dir / str(n)), task_name="fpirhc_sweep",
                      status=JobStatus.COMPLETED, _return_value=v) for n, o, v in zip(nums, job_overrides, values)]

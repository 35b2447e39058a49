"""The default launcher's work (``hydra_plugins.fpirhc_launcher.PoolLauncher`` calls :func:`launch`).

The sweep driver (:mod:`fpirhc.runs.sweep`) has already composed and validated every job (``prepare()``);
it hands them over with :func:`prepared`, keyed by the overrides Hydra will launch them with. The
launcher then, in the launching process:

1. turns each job into a :class:`~fpirhc.runs.jobs.JobSpec` (a job not handed over, e.g. when the
   launcher is used by another Hydra app, is composed here, once, never in the worker);
2. reports the jobs the store already holds (``cached``) without starting anything;
3. runs the others longest first (by a previous wall time of the same run id in the store, when there is
   one) on a persistent pool: ``backend=fork`` (default where the OS can fork: workers forked from the
   launching process after it loaded the compiled kernels, so they start in milliseconds instead of each
   importing fpirhc and loading numba's cache, about a second), ``loky`` (joblib's; started early by
   :func:`warm_up`), ``threading`` or ``dask`` (a dask.distributed cluster at ``address``, or a LocalCluster
   of ``n_jobs`` single-threaded workers); a single job to compute, or ``n_jobs=1``, runs in the launching
   process, as joblib does;
4. draws a sweep-level progress bar on stderr as results come back (``return_as="generator_unordered"``).

No job folder gets a ``.hydra``; each job's messages go to ``<sweep dir>/<num>/job.log`` (and stdout).
"""
from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path
from typing import Optional, Sequence

from .jobs import JOB_LOG, JobSpec, cached_outcome, job_key, job_logging
from .store import Store, code_fingerprint

__all__ = ["launch", "prepared", "is_prepared", "run_specs", "warm_up", "fork_early", "shutdown", "outcomes",
           "DEFAULTS"]

DEFAULTS = dict(n_jobs=2, backend="fork", address=None, batch_size=1, progress=None)
"""The launcher's keys and defaults (``conf/hydra/launcher/parallel.yaml`` sets the same)."""

_STATE: dict = {"specs": {}, "outcomes": {}, "warm": None, "fork": None}


@contextlib.contextmanager
def prepared(specs: dict):
    """Hand ``{jobs.job_key(num, overrides): JobSpec}`` to the launcher for the duration of a sweep; collect outcomes."""
    _STATE["specs"], _STATE["outcomes"] = dict(specs), {}
    try:
        yield _STATE["outcomes"]
    finally:
        _STATE["specs"] = {}
        warm, _STATE["warm"] = _STATE["warm"], None
        if warm is not None:
            warm.join()


def is_prepared(batch) -> bool:
    """True if every job of a Hydra batch (its override lists, numbered from 0) was handed over."""
    specs = _STATE["specs"]
    return bool(specs) and len(batch) <= len(specs) and all(job_key(i, o) in specs for i, o in enumerate(batch))


def outcomes() -> dict:
    """``{job num: outcome}`` of the jobs the pool launcher ran in the current :func:`prepared` block."""
    return _STATE["outcomes"]


# --------------------------------------------------------------------------------------------- the pool
def _pool_size(n_jobs: int) -> int:
    from joblib import cpu_count
    return max(1, cpu_count() + 1 + n_jobs) if n_jobs < 0 else int(n_jobs)


def warm_up(n_jobs: int, config=None):
    """Start the persistent loky pool in the background (workers import fpirhc and load the kernels).

    Called by the driver as soon as it knows at least two jobs will be computed, so the workers start
    while Hydra sets itself up. :func:`launch` waits for it before using the pool.
    """
    if _STATE["warm"] is not None or _pool_size(n_jobs) < 2:
        return

    def _go():
        from joblib import Parallel, delayed

        from .jobs import warm_worker
        try:
            Parallel(n_jobs=n_jobs, backend="loky")(delayed(warm_worker)(config) for _ in range(_pool_size(n_jobs)))
        except Exception:  # noqa: BLE001 - only a head start; the sweep itself reports real failures
            pass

    t = threading.Thread(target=_go, name="fpirhc-pool-warm-up", daemon=True)
    t.start()
    _STATE["warm"] = t


def _fork_pool(n_workers: int):
    """The persistent fork pool (a ``ProcessPoolExecutor`` on the fork context), made once per process."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = _STATE["fork"]
    if pool is None or pool[0] != n_workers:
        if pool is not None:
            pool[1].shutdown(wait=True)
        _STATE["fork"] = pool = (n_workers, ProcessPoolExecutor(n_workers, mp_context=multiprocessing.get_context("fork"),
                                                                initializer=_one_thread_env))
    return pool[1]


_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def _one_thread_env():
    """In a fork worker: the BLAS libraries it loads later (scipy's, for the kernels' LAPACK calls) start
    with one thread, as loky's workers do; those the driver had loaded are limited around the fork."""
    for k in _THREAD_VARS:
        os.environ[k] = "1"


def fork_early(n_jobs: int, config=None):
    """Fork the pool's workers now and have each load the kernels (a few steps of ``config``) while the
    driver sets up Hydra; the jobs then queue behind that warm-up. For a machine whose kernel cache is
    written (otherwise the driver compiles first, once: :func:`fpirhc.runs.sweep.warm_kernels`)."""
    from threadpoolctl import threadpool_limits

    from .jobs import warm_worker

    if _STATE["fork"] is not None or _pool_size(n_jobs) < 2:
        return
    with threadpool_limits(1):
        pool = _fork_pool(_pool_size(n_jobs))
        for _ in range(_pool_size(n_jobs)):
            pool.submit(warm_worker, config)


def _fork_outcomes(todo: list, n_jobs: int):
    """Yield outcomes as they finish on the fork pool; jobs are submitted in ``todo``'s order (longest first)."""
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

    from .jobs import run_in_worker

    from threadpoolctl import threadpool_limits

    # the workers (forked in here, inheriting it) run BLAS on one thread, as loky's workers do: two workers
    # of two OpenBLAS threads each on two cores made the main sweep's N = 20 jobs 2-3x slower
    with threadpool_limits(1):
        pool = _fork_pool(_pool_size(n_jobs))
        futures = [pool.submit(run_in_worker, s) for s in todo]
    try:
        for f in as_completed(futures):
            yield f.result()
    except BrokenProcessPool:
        _STATE["fork"] = None  # a worker died: the next sweep in this process gets a new pool
        raise


def shutdown():
    """Stop the persistent pool's idle workers (fork or loky, if this process started one)."""
    import sys

    pool, _STATE["fork"] = _STATE["fork"], None
    if pool is not None:
        with contextlib.suppress(Exception):
            pool[1].shutdown(wait=True)

    reusable = sys.modules.get("joblib.externals.loky.reusable_executor")
    executor = getattr(reusable, "_executor", None)
    if executor is not None:
        with contextlib.suppress(Exception):
            executor.shutdown(wait=True, kill_workers=True)


@contextlib.contextmanager
def _dask_client(address: Optional[str], n_jobs: int):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:  # prepare() checks this too, before anything starts
        raise RuntimeError("hydra.launcher.backend=dask needs dask.distributed: pip install 'fpirhc[dask]'") from e
    import logging

    quiet = logging.getLogger("distributed")  # its INFO chatter would come out in Hydra's [HYDRA] format
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    cluster = None
    try:
        if address:
            client = Client(address)
        else:
            cluster = LocalCluster(n_workers=_pool_size(n_jobs), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    finally:
        quiet.setLevel(level)


def _parallel_outcomes(todo: list, n_jobs: int, backend: str, address: Optional[str], batch_size):
    """Yield the outcomes of ``todo`` as they finish, on the chosen joblib backend."""
    from joblib import Parallel, delayed, parallel_config

    from .jobs import run_in_worker

    if backend == "fork":
        yield from _fork_outcomes(todo, n_jobs)
        return
    calls = (delayed(run_in_worker)(s) for s in todo)
    if backend == "dask":
        with _dask_client(address, n_jobs), parallel_config(backend="dask"):
            yield from Parallel(n_jobs=-1, return_as="generator_unordered", batch_size=batch_size)(calls)
        return
    warm = _STATE["warm"]
    if warm is not None:
        warm.join()
    yield from Parallel(n_jobs=n_jobs, backend=backend, return_as="generator_unordered", batch_size=batch_size,
                        pre_dispatch="all")(calls)


def _estimate(store: Store, rid: str) -> Optional[float]:
    """Wall seconds of a previous computation of this run (any status), if the store has one."""
    row = store.run_row(rid)
    try:
        return float((row["finished"] - row["started"]).total_seconds()) if row else None
    except Exception:  # noqa: BLE001 - an old row without times
        return None


def run_specs(specs: Sequence[JobSpec], n_jobs: int = 2, backend: str = "fork", address: Optional[str] = None,
              batch_size=1, progress: Optional[bool] = None, out: Optional[dict] = None) -> dict:
    """Run jobs (steps 2-4 of the module docstring); returns ``{num: outcome}`` (``out``, filled as jobs end).

    Never raises for a job. If the pool itself breaks (a worker killed, a dask scheduler unreachable) the
    error is logged and the jobs without an outcome are left out: the sweep reports them ``lost``.
    """
    from .jobs import LOGGER, execute
    from .progress import SweepBar

    out = {} if out is None else out
    code = code_fingerprint()
    stores: dict = {}
    todo = []
    for s in specs:
        store = stores.setdefault(s.store, Store(s.store))
        with job_logging(s.log_file):
            c = cached_outcome(s, store, code)
        if c is not None:
            out[s.num] = {**c, "wall_time": 0.0}
        else:
            todo.append(s)
    est = {s.num: _estimate(stores[s.store], s.run_id) for s in todo}
    todo.sort(key=lambda s: (est[s.num] is not None, -(est[s.num] or 0.0)))  # unknown first, then longest first
    if progress is None:
        progress = len(specs) > 1
    bar = SweepBar(len(specs), "[fpirhc.sweep] sweep", done=len(specs) - len(todo)) if progress and todo else None
    try:
        if backend != "dask" and (_pool_size(n_jobs) == 1 or len(todo) <= 1):
            for s in todo:
                with job_logging(s.log_file):
                    o = execute(s)
                out[s.num] = o
                if bar:
                    bar.update(o["status"])
        elif todo:
            try:
                for o in _parallel_outcomes(todo, n_jobs, backend, address, batch_size):
                    out[o["num"]] = o
                    if bar:
                        bar.update(o["status"])
            except Exception as e:  # noqa: BLE001 - the pool, not a job: the rest is reported lost
                with job_logging():
                    LOGGER.error(f"the {backend} pool failed after {len(out)} of {len(specs)} jobs: "
                                 f"{type(e).__name__}: {e}")
    finally:
        if bar:
            bar.close()
    return out


# --------------------------------------------------------------------------------------------- Hydra side
def _compose_spec(launcher, num: int, overrides: list) -> JobSpec:
    """A job the driver did not hand over: composed once, here (as Hydra's basic launcher would)."""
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
                   opts.get("progress"), opts.get("fail_at_horizon"))


def launch(launcher, job_overrides: Sequence[Sequence[str]], initial_job_idx: int):
    """``Launcher.launch`` of the pool launcher: one ``JobReturn`` per job, status string as return value."""
    from hydra.core.utils import JobReturn, JobStatus

    sweep_dir = Path(str(launcher.config.hydra.sweep.dir))
    specs = []
    for i, overrides in enumerate(job_overrides):
        num = initial_job_idx + i
        spec = _STATE["specs"].get(job_key(num, overrides))
        if spec is None:
            spec = _compose_spec(launcher, num, overrides)
        spec.log_file = str(sweep_dir / str(num) / JOB_LOG)
        specs.append(spec)
    opts = {k: launcher.params.get(k, v) for k, v in DEFAULTS.items()}
    single = len(specs) == 1 and initial_job_idx == 0
    done = run_specs(specs, n_jobs=int(opts["n_jobs"]), backend=str(opts["backend"]), address=opts["address"],
                     batch_size=opts["batch_size"], progress=opts["progress"] if not single else False,
                     out=_STATE["outcomes"])
    return [JobReturn(overrides=list(o), working_dir=str(sweep_dir / str(s.num)), task_name="fpirhc_sweep",
                      status=JobStatus.COMPLETED, _return_value=str(done.get(s.num, {}).get("status", "lost")))
            for o, s in zip(job_overrides, specs)]

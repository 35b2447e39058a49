"""Running many jobs on a few workers: chunks sized to their cost, streamed, a dead worker replaced.

:func:`dispatch` takes the jobs to compute (an iterator: the sweep driver composes them while they run) and
hands them to the workers in *chunks*: a chunk is one task (:func:`fpirhc.runs.jobs.run_chunk_in_worker`)
that computes its jobs and commits them to the store as one batch. A chunk of short jobs amortises what a
task costs (a pickle each way, a lock file, the batch's fsyncs) over many runs; a long job gets a chunk of
its own. Chunk sizes follow the measured cost of the jobs done so far (:class:`Chunker`): aim at about
:data:`CHUNK_SECONDS` of compute a chunk, at most :data:`MAX_CHUNK` jobs, and never so many that the last
chunks leave a worker idle. At most ``2 x workers`` chunks are in flight, so a sweep of 100,000 jobs holds
only those in memory.

Backends: ``fork`` (a persistent ``ProcessPoolExecutor`` on the fork context; a worker that dies takes its
chunk with it: the pool is replaced and the chunks it lost are run once more, those that die twice are
``lost``), joblib's ``loky`` / ``threading``, and ``dask`` (a dask.distributed cluster: each chunk is a task).
"""
from __future__ import annotations

import contextlib
import os
import time
import weakref
from collections import deque
from typing import Iterable, Iterator, Optional

from .chunks import CHUNK_SECONDS, MAX_CHUNK, Chunker  # re-exported: the pool's chunks
from .interrupt import Deferred
from .locks import pid_alive

__all__ = ["dispatch", "Chunker", "CHUNK_SECONDS", "MAX_CHUNK", "pool_size", "fork_pool", "shutdown_fork",
           "one_thread_env"]

_STATE: dict = {"fork": None}


def pool_size(n_jobs: int) -> int:
    from joblib import cpu_count
    return max(1, cpu_count() + 1 + n_jobs) if n_jobs < 0 else int(n_jobs)


# --------------------------------------------------------------------------------------------- the fork pool
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def one_thread_env(running_dir: Optional[str] = None):
    """In a fork worker: the BLAS libraries it loads later (scipy's, for the kernels' LAPACK calls) start
    with one thread, as loky's workers do; those the driver had loaded are limited around the fork. The worker
    notes the job it computes in ``running_dir`` (:data:`fpirhc.runs.jobs.RUNNING`)."""
    import signal

    for k in _THREAD_VARS:
        os.environ[k] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the driver decides
    # (:class:`~fpirhc.runs.interrupt.Deferred`), so a worker finishes and commits its chunk instead of losing it
    from . import jobs
    from .joblog import forget_logging

    forget_logging()  # the driver's logging blocks are not this worker's
    jobs.RUNNING["dir"] = running_dir


FORKED: "weakref.WeakSet" = weakref.WeakSet()
"""The fork pools that have forked their workers (a ``ProcessPoolExecutor`` on the fork context starts all of them
at its first submit, and never again)."""


def fork_pool(n_workers: int):
    """The persistent fork pool (a ``ProcessPoolExecutor`` on the fork context), made once per process."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = _STATE["fork"]
    if pool is None or pool[0] != n_workers:
        if pool is not None:
            pool[1].shutdown(wait=True)
        _STATE["fork"] = pool = (n_workers, ProcessPoolExecutor(n_workers, mp_context=multiprocessing.get_context("fork"),
                                                                initializer=one_thread_env,
                                                                initargs=(_running_dir(),)))
    return pool[1]


def _running_dir() -> str:
    """This driver's folder of the workers' notes of the job each computes (made once per process)."""
    import tempfile

    d = _STATE.get("running")
    if d is None or _STATE.get("running_pid") != os.getpid() or not os.path.isdir(d):
        base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
        d = _STATE["running"] = tempfile.mkdtemp(prefix="fpirhc-running-", dir=base)
        _STATE["running_pid"] = os.getpid()
    return d


def _running() -> dict:
    """``{worker pid: (job num, started epoch)}`` of the jobs the fork pool's workers note they are computing."""
    d, out = _STATE.get("running"), {}
    if not d or not os.path.isdir(d):
        return out
    for name in os.listdir(d):
        try:
            num, t0 = open(os.path.join(d, name)).read().split()
            out[int(name)] = (int(num), float(t0))
        except (OSError, ValueError):
            continue
    return out


def has_fork_pool() -> bool:
    return _STATE["fork"] is not None


def shutdown_fork(kill: bool = False):
    pool, _STATE["fork"] = _STATE["fork"], None
    if pool is not None:
        with contextlib.suppress(Exception):
            if kill:
                for p in list(getattr(pool[1], "_processes", {}).values()):
                    with contextlib.suppress(Exception):
                        p.kill()
            pool[1].shutdown(wait=True, cancel_futures=True)


def _fork_results(chunks: Iterator[list], n_workers: int, run, chunker: Chunker,
                  job_timeout: Optional[float] = None) -> Iterator[tuple]:
    """Yield ``(chunk, outcomes or None)`` as chunks finish on the fork pool. In flight: at most 2 x workers
    chunks. A dead worker breaks the pool: it is replaced, and of the chunks it lost, the job a dead worker was
    computing (its note, :func:`_running`) runs once more on its own (``(chunk, None)``, lost, if it kills its
    worker again) while the others run again as they were; a job past ``job_timeout`` seconds has its worker
    killed and comes back ``failed`` (outcome ``timeout``). Without any note of who died, every lost chunk runs
    once more and is lost the second time."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    from threadpoolctl import threadpool_limits

    inflight: dict = {}
    retry: deque = deque()
    tried: set = set()
    deaths: dict = {}
    timed_out: dict = {}
    source = iter(chunks)
    exhausted = False

    def submit(pool, chunk) -> bool:
        try:
            if pool in FORKED:
                f = pool.submit(run, chunk)
            else:  # the pool forks its workers at its first submit: they inherit one BLAS thread (two on two cores)
                with threadpool_limits(1):  # (2 ms a call: around every submit, 43% of the driver's busy samples)
                    f = pool.submit(run, chunk)
                FORKED.add(pool)
        except BrokenProcessPool:  # a worker died since the pool was made: this chunk never started, it is
            retry.appendleft(chunk)  # the next pool's first (not a try: it was never run)
            return False
        inflight[f] = (chunk, time.perf_counter())
        return True

    def lost(chunks_lost: list, culprits: set) -> Iterator[tuple]:
        for chunk in chunks_lost:
            mine = [s for s in chunk if s.num in culprits or s.num in timed_out]
            nums = {s.num for s in mine}
            if not culprits:  # nobody noted: the old rule, the whole chunk once more
                key = tuple(s.num for s in chunk)
                if key in tried:
                    yield chunk, None
                else:
                    tried.add(key)
                    retry.append(chunk)
                continue
            rest = [s for s in chunk if s.num not in nums]
            if rest:
                retry.append(rest)  # they did not kill the worker: they run again as they were
            for spec in mine:
                if spec.num in timed_out:
                    yield [spec], [_timeout_outcome(spec, job_timeout, timed_out.pop(spec.num))]
                    continue
                deaths[spec.num] = deaths.get(spec.num, 0) + 1
                if deaths[spec.num] >= 2:
                    yield [spec], None
                else:
                    retry.append([spec])  # once more, on its own

    intr = Deferred(lambda: f"[fpirhc.sweep] interrupted: finishing the {len(inflight)} chunk(s) in flight "
                    f"({sum(len(c) for c, _ in inflight.values())} job(s)) so that their runs are stored; Ctrl-C "
                    f"again abandons them")
    try:
        with intr:  # a first Ctrl-C only notes: nothing more is handed out, what is in flight is yielded
            while True:
                pool = fork_pool(n_workers)
                refused = False
                while not intr.asked and len(inflight) < 2 * n_workers:
                    if retry:
                        chunk = retry.popleft()
                    elif exhausted:
                        break
                    else:
                        chunk = next(source, None)
                        if chunk is None:
                            exhausted = True
                            break
                    if not submit(pool, chunk):
                        refused = True
                        break
                if not inflight:
                    if intr.asked:  # everything in flight at the Ctrl-C is yielded: the sweep stops here
                        raise KeyboardInterrupt
                    if not refused:
                        return
                    shutdown_fork(kill=True)  # broken with nothing of ours in it (a worker died idle): a new pool
                    _clear_notes()
                    continue
                done, _ = wait(list(inflight), timeout=1.0 if job_timeout else None, return_when=FIRST_COMPLETED)
                if job_timeout:
                    now = time.time()
                    for pid, (num, t0) in _running().items():
                        if now - t0 > job_timeout and pid_alive(pid) and num not in timed_out:
                            timed_out[num] = now - t0
                            with contextlib.suppress(OSError):
                                os.kill(pid, 9)
                broken, gone = False, []
                for f in done:
                    chunk, t0 = inflight.pop(f)
                    try:
                        outs = f.result()
                    except BrokenProcessPool:
                        broken = True
                        gone.append(chunk)
                        continue
                    chunker.observe(sum(o.get("wall_time", 0.0) or 0.0 for o in outs), len(outs))
                    yield chunk, outs
                if broken:
                    for f, (chunk, _) in list(inflight.items()):  # every chunk of the broken pool is gone with it
                        inflight.pop(f)
                        gone.append(chunk)
                    dead = _died_by_themselves(pool)  # before the survivors are killed below
                    notes = _running()
                    culprits = {num for pid, (num, _) in notes.items() if pid in dead}
                    shutdown_fork(kill=True)
                    _clear_notes()
                    yield from lost(gone, culprits | set(timed_out))
    finally:
        if intr.count > 1:  # a second Ctrl-C (here or in the caller, which then closes us): the chunks are abandoned
            shutdown_fork(kill=True)
            _clear_notes()


def _died_by_themselves(pool, grace: float = 5.0) -> set:
    """The pids of a broken pool's workers that died of their own (exit, crash, SIGKILL), not those the pool
    terminated after it broke (SIGTERM) or that still run after ``grace`` seconds: what each was computing is
    what killed it.

    A worker has ended when its sentinel is ready; its exit code is read until it is known. The pool's manager
    thread joins the same workers meanwhile: when it reaps one first, ``exitcode`` reads None here (``waitpid``
    fails with ECHILD) until that thread stores the status. Read once (``join``, then ``exitcode``), the worker
    that had died of its own was missed in about 1 of 200 breaks, and its job was not known as the culprit."""
    import signal
    from multiprocessing.connection import wait as ready

    procs = dict(getattr(pool, "_processes", None) or {})
    deadline = time.monotonic() + grace
    codes: dict = {}
    while len(codes) < len(procs):
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            waiting = {p.sentinel: pid for pid, p in procs.items() if pid not in codes}
            ended = ready(list(waiting), timeout=left)
        except (OSError, ValueError):  # a worker's handle closed under us: what is known is the answer
            with contextlib.suppress(Exception):
                codes.update({pid: p.exitcode for pid, p in procs.items() if pid not in codes})
            break
        for sentinel in ended:
            code = procs[waiting[sentinel]].exitcode
            if code is not None:
                codes[waiting[sentinel]] = code
        if ended and len(codes) < len(procs):
            time.sleep(0.002)  # ended, status not stored yet by the thread that reaped it
    return {pid for pid, code in codes.items() if code is not None and code != -signal.SIGTERM}


def _timeout_outcome(spec, limit: float, seconds: float) -> dict:
    return {"num": spec.num, "overrides": spec.overrides, "status": "failed", "run_id": spec.run_id, "pid": None,
            "error": f"exceeded job_timeout={limit:g} s (ran {seconds:.1f} s; its worker was killed and replaced)",
            "wall_time": seconds, "timeout": True}


def _clear_notes():
    d = _STATE.get("running")
    if d and os.path.isdir(d):
        for name in os.listdir(d):
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(d, name))


def _joblib_results(chunks: Iterator[list], n_workers: int, backend: str, run, chunker: Chunker,
                    address: Optional[str], batch_size) -> Iterator[tuple]:
    from joblib import Parallel, delayed, parallel_config

    pending: dict = {}

    def tagged(chunk):
        return id(chunk), run(chunk)

    def calls():
        for c in chunks:
            pending[id(c)] = c
            yield delayed(tagged)(c)

    def consume(results):
        for key, outs in results:
            chunk = pending.pop(key, None)
            chunker.observe(sum(o.get("wall_time", 0.0) or 0.0 for o in outs), len(outs))
            yield chunk, outs

    if backend == "dask":
        from .dask_client import dask_client

        with dask_client(address, n_workers) as client, parallel_config(backend="dask"):
            if address:  # a cluster's own workers run the chunks: size them for those (not for n_jobs)
                chunker.workers = max(1, sum(client.nthreads().values()))  # its workers' threads, all of them
            yield from consume(Parallel(n_jobs=-1, return_as="generator_unordered", batch_size=batch_size,
                                        pre_dispatch="2*n_jobs")(calls()))
        return
    yield from consume(Parallel(n_jobs=n_workers, backend=backend, return_as="generator_unordered",
                                batch_size=batch_size, pre_dispatch="2*n_jobs")(calls()))


def dispatch(jobs: Iterable, n_jobs: int, backend: str, run, chunker: Chunker, address: Optional[str] = None,
             batch_size=1, job_timeout: Optional[float] = None) -> Iterator[tuple]:
    """``(chunk, outcomes or None)`` for chunks of ``jobs`` as they finish, run by ``run(chunk)`` on the backend.

    With one worker (and not dask) the chunks run here, one after the other (with a ``job_timeout``: on a
    fork pool of one worker, which can be killed).
    """
    chunks = chunker.chunks(iter(jobs))
    workers = pool_size(n_jobs)
    if backend == "fork" and job_timeout:
        yield from _fork_results(chunks, workers, run, chunker, job_timeout)
        return
    if backend != "dask" and workers == 1:  # in this process: a first Ctrl-C lets the running chunk finish
        running = [0]
        with Deferred(lambda: f"[fpirhc.sweep] interrupted: finishing the chunk in this process ({running[0]} "
                              f"job(s)) so that its runs are stored; Ctrl-C again abandons it") as intr:
            for chunk in chunks:
                if intr.asked:  # the Ctrl-C came between chunks
                    raise KeyboardInterrupt
                running[0] = len(chunk)
                t0 = time.perf_counter()
                outs = run(chunk)
                running[0] = 0
                chunker.observe(time.perf_counter() - t0, len(chunk))
                yield chunk, outs
                if intr.asked:
                    raise KeyboardInterrupt
        return
    if backend == "fork":
        yield from _fork_results(chunks, workers, run, chunker)
        return
    yield from _joblib_results(chunks, workers, backend, run, chunker, address, batch_size)

"""The fork pool's races, forced: each test makes one interleaving happen every time (it failed on main).

The fault tests of tests/test_launcher.py met these interleavings about one run in ten when they ran together:
a worker that dies at once (the job kills it) breaks the pool while the driver is still handing over the next
chunks, and the chunk whose hand-over the broken pool refused was dropped: its jobs vanished, neither run nor
said lost. Here a pool's second and later hand-overs wait until its first chunk has ended, so the break always
falls between two hand-overs. The jobs are stand-ins (no simulation): what is tested is the driver's
bookkeeping. Every worker is a child of this process, two at most, killed by pid at the end of each test.
"""
from __future__ import annotations

import os
import signal
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass

import pytest

from fpirhc.runs import pool


@dataclass(frozen=True)
class Job:
    num: int


def _run(chunk):
    """A worker's task: job 1 notes itself and kills its worker (as a job that segfaults); the others are ok."""
    from fpirhc.runs import jobs

    for s in chunk:
        if s.num == 1:
            jobs._mark(1)
            os._exit(3)
    return [{"num": s.num, "status": "ok", "pid": os.getpid(), "wall_time": 0.0} for s in chunk]


@pytest.fixture
def workers(monkeypatch):
    """Every future handed to a fork pool and the pids of the workers that ran them; each worker still alive at
    the end is killed."""
    seen = {"pids": set(), "futures": []}
    real = ProcessPoolExecutor.submit

    def note(self, *a, **k):
        f = real(self, *a, **k)
        seen["pids"].update(getattr(self, "_processes", None) or {})
        seen["futures"].append(f)
        return f

    monkeypatch.setattr(ProcessPoolExecutor, "submit", note)
    yield seen
    pool.shutdown_fork(kill=True)
    for pid in seen["pids"]:
        if pool.pid_alive(pid):
            os.kill(pid, signal.SIGKILL)


@pytest.fixture
def hand_over_after_the_first_chunk(monkeypatch, workers):
    """A pool's second and later hand-overs wait (up to 60 s) until the first chunk it was given has ended:
    a first chunk that kills its worker has broken the pool by then."""
    first: dict = {}
    real = ProcessPoolExecutor.submit  # the workers fixture's, which notes the pids

    def submit(self, *a, **k):
        if id(self) in first:
            wait_futures([first[id(self)]], timeout=60)  # the manager marks the pool broken, then fails its futures
            return real(self, *a, **k)
        f = first[id(self)] = real(self, *a, **k)
        return f

    monkeypatch.setattr(ProcessPoolExecutor, "submit", submit)


def _results(chunks, n_workers=2):
    got = list(pool._fork_results(iter(chunks), n_workers, _run, pool.Chunker(n_workers)))
    done = sorted(o["num"] for _, outs in got if outs for o in outs)
    lost = sorted(s.num for c, outs in got if outs is None for s in c)
    return done, lost


def test_a_chunk_the_broken_pool_refuses_at_hand_over_runs_on_the_next_pool(hand_over_after_the_first_chunk):
    """Job 1 kills its worker before the driver has handed over the next chunks: on main the chunk refused at
    hand-over (job 0, then job 2 on the next pool) was dropped without a word; now it waits for the next pool.
    Job 1 is lost after its second death, every other job ends."""
    done, lost = _results([[Job(1)], [Job(0)], [Job(2)], [Job(3)], [Job(4)]])
    assert (done, lost) == ([0, 2, 3, 4], [1])


def test_a_chunk_refused_with_nothing_in_flight_is_not_the_end_of_the_sweep(workers):
    """A worker dies while idle (the OOM killer, an operator's kill) when nothing runs: on main every later
    hand-over was refused by the broken pool and dropped, and the driver, with nothing left in flight, returned:
    every job not yet handed over vanished. Now the pool is replaced and they run."""
    def chunks():
        yield from ([Job(n)] for n in (0, 2, 3))
        wait_futures(workers["futures"], timeout=60)  # nothing runs now: both workers are idle
        ex = pool._STATE["fork"][1]
        os.kill(next(iter(ex._processes)), signal.SIGKILL)
        deadline = time.monotonic() + 60
        while not ex._broken and time.monotonic() < deadline:
            time.sleep(0.02)
        assert ex._broken
        yield from ([Job(n)] for n in (4, 5, 6))

    got = list(pool._fork_results(chunks(), 2, _run, pool.Chunker(2)))
    assert sorted(o["num"] for _, outs in got for o in outs) == [0, 2, 3, 4, 5, 6]


class _Reaped:
    """A worker that has ended (its sentinel is ready) but whose status another thread reaped and has not stored
    yet: ``Popen.poll`` answers None on ECHILD, so ``exitcode`` reads None for a while, then the code. This is the
    pool's manager thread joining its workers while the driver reads their exit codes (measured with real pools:
    the worker that died of its own read None in 1 of 200 breaks, and the old rule was used)."""

    def __init__(self, code, nones):
        r, w = os.pipe()
        os.close(w)
        self.sentinel, self._code, self._nones = r, code, nones

    @property
    def exitcode(self):
        if self._nones > 0:
            self._nones -= 1
            return None
        return self._code

    def join(self, timeout=None):
        return None  # the status is not this thread's to reap (ECHILD)

    def close(self):
        os.close(self.sentinel)


def test_a_worker_whose_status_another_thread_reaped_still_counts_as_dead_of_its_own():
    from types import SimpleNamespace

    procs = {101: _Reaped(3, 3), 102: _Reaped(-signal.SIGTERM, 2), 103: _Reaped(-signal.SIGKILL, 0)}
    try:
        assert pool._died_by_themselves(SimpleNamespace(_processes=procs)) == {101, 103}
    finally:
        for p in procs.values():
            p.close()

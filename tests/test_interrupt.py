"""Ctrl-C on a sweep: what finished is stored and said, nothing half done, a rerun runs only the rest.

A terminal's Ctrl-C sends SIGINT to the whole foreground process group: the driver and its fork workers.
Before, the driver died with a KeyboardInterrupt traceback and the chunks in flight were lost with their
workers' KeyboardInterrupts. Now the workers ignore SIGINT, the driver hands out no more chunks, waits for
those in flight (committed as batches), prints the summary and one line saying how to go on, and exits 130.
With one worker the chunks run in the driver, and a Ctrl-C lets the chunk running there finish the same way.
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from fpirhc.runs.sweep import INTERRUPTED_EXIT

from test_faults import ENV, said, verified

ARGS = ["scenario=fig9", "T=0.05", "optimizer.iterations=1", "cost.M=range(1,41)"]
SAID = {2: r"interrupted: finishing the \d+ chunk\(s\) in flight",  # the fork pool (pool.dispatch)
        1: r"interrupted: finishing the chunk in this process \(\d+ job\(s\)\)"}  # one worker: in the driver


def _stored(store) -> int:
    from fpirhc.runs.store import read_runs

    return len(read_runs(store)) if (store / "runs").exists() else 0


@pytest.mark.slow
@pytest.mark.parametrize("n_jobs", [2, 1])
def test_ctrl_c_stores_what_finished_says_so_and_a_rerun_runs_the_rest(tmp_path, capsys, n_jobs):
    s = tmp_path / "s"
    args = [*ARGS, f"hydra.launcher.n_jobs={n_jobs}"]
    # pure-Python kernels (FPIRHC_NUMBA=0): each job takes long enough that the sweep is mid-way when stopped
    p = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *args, f"store={s}"], cwd=tmp_path, env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not list(s.glob("runs/*.parquet")) and p.poll() is None:
            time.sleep(0.05)
        assert p.poll() is None and list(s.glob("runs/*.parquet")), "no batch committed before the sweep ended"
        os.killpg(p.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the driver and every worker
        out, err = p.communicate(timeout=180)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == INTERRUPTED_EXIT, (p.returncode, err[-2000:])
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert re.search(SAID[n_jobs], err), err[-2000:]
    assert f"interrupted (exit {INTERRUPTED_EXIT}): the runs finished are stored" in err, err[-2000:]
    n = _stored(s)
    ok = said(out + err, "ok")
    assert 0 < n < 40 and len(ok) == n, (n, len(ok))  # every job said ok is stored, and only those
    m = re.search(r"ok (\d+) / cached (\d+)", out)
    assert m and int(m.group(1)) == n, out[-2000:]  # the summary agrees with the store
    verified(s, n, capsys)  # nothing half written, no lock left
    again = subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args, f"store={s}"], cwd=tmp_path, env=ENV,
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"ok {40 - n} / cached {n}" in again.stdout, again.stdout[-2000:]
    verified(s, 40, capsys)


# ------------------------------------------------------------------ the dispatch loop itself, no sweep around it
class _Job:
    def __init__(self, num):
        self.num = num


def _ran_job(chunk, where):
    """A chunk run in a fork worker: notes each job it ran (a file), as a committed batch would be on disk."""
    time.sleep(0.2)
    for s in chunk:
        (where / str(s.num)).touch()
    return [{"num": s.num, "status": "ok", "wall_time": 0.2} for s in chunk]


@pytest.mark.parametrize("n_jobs", [2, 1])
def test_a_ctrl_c_while_the_caller_counts_a_chunk_loses_no_outcome(tmp_path, n_jobs):
    """The interrupt lands where it used to lose outcomes: in the caller's loop body, after a chunk's outcomes
    were handed over and before they are counted. Every chunk that ran (in flight at the Ctrl-C) is still
    handed over and counted, then the loop raises KeyboardInterrupt; nothing is handed out after the Ctrl-C.
    (With a handler that raised at once, the caller got the KeyboardInterrupt with this chunk uncounted and the
    chunks in flight never handed over.)"""
    import functools

    from fpirhc.runs import pool

    jobs = [_Job(i) for i in range(40)]
    run = functools.partial(_ran_job, where=tmp_path)
    counted, interrupted = [], False
    before = signal.getsignal(signal.SIGINT)
    try:
        gen = pool.dispatch(iter(jobs), n_jobs, "fork", run, pool.Chunker(n_jobs))
        try:
            for i, (chunk, outs) in enumerate(gen):
                if i == 1:
                    os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C, delivered here, before this chunk is counted
                counted += [o["num"] for o in outs]
        except KeyboardInterrupt:
            interrupted = True
    finally:
        pool.shutdown_fork(kill=True)  # the pool's workers (at most n_jobs), stopped by their handles
    ran = sorted(int(p.name) for p in tmp_path.iterdir())
    assert interrupted
    assert sorted(counted) == ran  # every job that ran is counted, and only those
    assert 0 < len(ran) < 40  # the sweep stopped: nothing was handed out after the Ctrl-C
    assert signal.getsignal(signal.SIGINT) is before  # the handler is put back

"""Run locks across hosts: a holder renews its locks (heartbeat), and a lock of another host that nobody has
renewed for the lease is taken over without ``force`` (a job killed on another node no longer blocks its run)."""
from __future__ import annotations

import json
import os
import time

import pytest

from fpirhc.runs import locks as L
from fpirhc.runs import store as st


def _foreign(path, age: float):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"pid": 1, "host": "another-node", "time": time.time() - age}))
    os.utime(path, (time.time() - age, time.time() - age))


def test_another_hosts_lock_is_honoured_within_the_lease_and_taken_over_after_it(tmp_path):
    store = st.Store(tmp_path)
    lock = tmp_path / "locks" / "abc.lock"
    _foreign(lock, L.LEASE - 30)  # renewed 30 s before the lease ends: its holder may well be computing
    with pytest.raises(st.LockHeld, match="pid 1 on another-node"):
        with store.lock("abc"):
            pass
    _foreign(lock, L.LEASE + 30)  # not renewed for longer than the lease: its holder is gone
    with store.lock("abc"):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert not lock.exists()
    _foreign(lock, L.LEASE + 30)  # the same through a chunk's locks
    with store.lock_many(["abc", "def"]) as refused:
        assert refused == {} and json.loads(lock.read_text())["pid"] == os.getpid()


def test_a_holder_renews_its_locks_while_it_holds_them(tmp_path, monkeypatch):
    monkeypatch.setattr(L, "HEARTBEAT", 0.05)
    store = st.Store(tmp_path)
    old = time.time() - 3600
    with store.lock_many(["r1", "r2", "r3"]) as refused:
        assert not refused
        paths = [tmp_path / "locks" / f"{r}.lock" for r in ("r1", "r2", "r3")]
        os.utime(paths[2], (old, old))  # one inode under three names: all three look an hour old
        assert all(p.stat().st_mtime < old + 1 for p in paths)
        deadline = time.time() + 30
        while time.time() < deadline and any(p.stat().st_mtime < old + 1 for p in paths):
            time.sleep(0.05)
        assert all(time.time() - p.stat().st_mtime < 30 for p in paths)  # renewed, every name
    assert not any(p.exists() for p in paths)
    with store.lock("single"):
        p = tmp_path / "locks" / "single.lock"
        os.utime(p, (old, old))
        deadline = time.time() + 30
        while time.time() < deadline and p.stat().st_mtime < old + 1:
            time.sleep(0.05)
        assert time.time() - p.stat().st_mtime < 30
    assert set(k for k in L._BEATING if k != "thread") == set()  # nothing left to renew after release


def test_a_sweep_missing_only_runs_another_live_job_holds_exits_3_and_0_once_they_are_stored(tmp_path, monkeypatch,
                                                                                            capsys):
    """``locked`` is no success when the run was never stored: the sweep waits for the lock's live holder (here:
    a second), then says which run is missing and exits 3; a locked run its holder has stored is a success.
    (Two sweeps racing for the same runs, where the holder stores it during the wait: tests/test_index.py and
    tests/test_faults.py.)"""
    from fpirhc.runs import sweep as S
    from fpirhc.runs.sweep import LOCKED_EXIT, _locked_not_stored, main

    monkeypatch.setattr(S, "LOCKED_WAIT", 1.0)  # the holder (this test) never stores it: wait a second only
    monkeypatch.setenv("FPIRHC_NUMBA", "0")
    monkeypatch.chdir(tmp_path)
    quick = ["scenario=fig9", "T=0.05", "optimizer.iterations=1", "hydra/launcher=serial", "store=s"]
    assert main(["+horizon=6", *quick]) == 0  # stores horizon 6
    capsys.readouterr()
    from fpirhc.runs.scenarios import scenario_config

    rid = st.run_id(scenario_config("fig9", T=0.05, horizon=10, **{"optimizer.iterations": 1}))
    with st.Store(tmp_path / "s").lock(rid):  # a live job (this process) holds horizon 10's run
        code = main(["+horizon=6,10", *quick])
    out = capsys.readouterr().out
    assert code == LOCKED_EXIT == 3 and "1 locked run(s) not in the store" in out and rid in out
    assert "waiting for 1 run(s) other live jobs are computing" in out
    assert "ok 0 / cached 1" in out and "locked 1" in out
    stored = st.run_id(scenario_config("fig9", T=0.05, horizon=6, **{"optimizer.iterations": 1}))
    assert _locked_not_stored({0: {"status": "locked", "run_id": stored}}, tmp_path / "s") == 0
    assert _locked_not_stored({0: {"status": "locked", "run_id": rid}, 1: {"status": "ok", "run_id": stored}},
                              tmp_path / "s") == 1


def test_a_damaged_lock_is_taken_over_at_once_but_a_young_empty_one_is_not(tmp_path):
    """A lock is linked into place with its holder written, so bytes that are no holder are damage, never a write
    in progress (a sweep used to skip such a run for a minute, exit 0 with the run missing); an empty young lock
    may still be an older fpirhc's write in progress, and is honoured for UNWRITTEN_GRACE."""
    store = st.Store(tmp_path)
    lock = tmp_path / "locks" / "abc.lock"
    lock.parent.mkdir()
    lock.write_bytes(b"\x00garbage{")
    with store.lock("abc"):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    lock.touch()
    with pytest.raises(st.LockHeld, match="still writing its lock"):
        with store.lock("abc"):
            pass

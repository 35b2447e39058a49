"""Fault suite (issue 13): kills, damaged files, a full disk, concurrent sweeps, empty locks.

Every test ends with the store verified by ``python -m fpirhc.store verify`` (each committed run's files
match the checksums in its runs row) and checks that the sweep reported only what is true.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import fpirhc.store as store_cli
from fpirhc.runs import jobs as _jobs
from fpirhc.runs import locks as _locks
from fpirhc.runs import store as st
from fpirhc.runs import tables as _tables
from fpirhc.runs.prepare import prepare

QUICK = ["scenario=fig9", "T=0.1", "optimizer.iterations=1", "hydra/launcher=serial"]
ENV = {**os.environ, "FPIRHC_NUMBA": "0", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
ENV.pop(st.STORE_ENV, None)


def sweep(cwd, *args, env=None, timeout=180):
    return subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=cwd, capture_output=True, text=True,
                          env={**ENV, **(env or {})}, timeout=timeout)


@pytest.fixture(autouse=True)
def _no_numba(monkeypatch):
    monkeypatch.setenv("FPIRHC_NUMBA", "0")


def job_lines(p) -> list[str]:
    """The job lines of a sweep's output (its own format or Hydra's), without progress bars."""
    text = p if isinstance(p, str) else p.stdout + p.stderr
    return [ln for ln in text.splitlines() if re.search(r"(\] |- )job \d+ ", ln)
            and not re.search(r"\d+/\d+ horizons", ln)]


def said(p, status: str) -> list[str]:
    """The job lines of a sweep that end a job with ``status``."""
    return [ln for ln in job_lines(p) if re.search(rf"job \d+ {status} ", ln)]


def verified(store: Path, n: int, capsys):
    """``python -m fpirhc.store verify`` says every one of the ``n`` committed runs verifies."""
    capsys.readouterr()
    code = store_cli.main(["verify", "--store", str(store)])
    out = capsys.readouterr().out
    assert code == 0 and f"all {n} runs verified" in out, out
    assert not [p for p in (store / "locks").glob("*")] if (store / "locks").exists() else True
    assert not list(store.rglob("*.tmp")), list(store.rglob("*.tmp"))


def rid_of(*args) -> str:
    return prepare(list(args))[1][0].run_id


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A store with one committed ok run of QUICK (copied by each test that damages it)."""
    cwd = tmp_path_factory.mktemp("base")
    p = sweep(cwd, *QUICK, f"store={cwd / 's'}")
    assert p.returncode == 0, p.stdout + p.stderr
    return cwd / "s", rid_of(*QUICK)


@pytest.fixture()
def copy(base, tmp_path):
    src, rid = base
    shutil.copytree(src, tmp_path / "s")
    return tmp_path / "s", rid


# ------------------------------------------------------------------------------------------ damaged files
def test_midfile_corruption_with_an_intact_footer_is_found_said_and_repaired(copy, tmp_path, capsys):
    s, rid = copy
    f = st.Store(s).data_file("steps", rid)
    data = bytearray(f.read_bytes())
    mid = len(data) // 2 - 2048
    data[mid:mid + 4096] = bytes(4096)
    f.write_bytes(data)
    pq.read_metadata(f)  # the footer is intact: the old completeness check passed this file
    assert st.Store(s).check(rid, st.code_fingerprint()) == (False, "steps file damaged (checksum)")
    capsys.readouterr()
    assert store_cli.main(["verify", "--store", str(s)]) == 1
    out = capsys.readouterr().out
    assert f"damaged  run {rid}: steps file damaged (checksum)" in out and "1 of 1 runs damaged" in out
    p = sweep(tmp_path, *QUICK, f"store={s}")
    lines = job_lines(p)
    assert p.returncode == 0
    assert any("stale" in ln and "steps file damaged (checksum); recomputing" in ln for ln in lines), lines
    assert not said(p, "cached") and len(said(p, "ok")) == 1, lines
    verified(s, 1, capsys)
    p = sweep(tmp_path, *QUICK, f"store={s}")  # and now it is cached, truly
    assert len(said(p, "cached")) == 1 and "files verified" in said(p, "cached")[0]


def test_verify_repair_recomputes_damaged_runs_through_the_job_path(copy, capsys):
    s, rid = copy
    f = st.Store(s).data_file("horizons", rid)
    data = bytearray(f.read_bytes())
    data[len(data) // 3] ^= 0xFF
    f.write_bytes(data)
    before = st.Store(s).run_row(rid)
    capsys.readouterr()
    assert store_cli.main(["verify", "--store", str(s), "--repair"]) == 0
    out = capsys.readouterr().out
    assert "horizons file damaged (checksum)" in out and f"repaired: run {rid} ok" in out, out
    after = st.Store(s).run_row(rid)
    assert after["finished"] > before["finished"] and after["rms_error"] == before["rms_error"]
    assert not f.exists()  # the damaged batch, superseded by the repair, is gone
    verified(s, 1, capsys)


def test_a_truncated_file_is_recomputed_with_a_line_saying_why(copy, tmp_path, capsys):
    s, rid = copy
    f = st.Store(s).data_file("horizons", rid)
    size = f.stat().st_size
    os.truncate(f, size // 2)
    p = sweep(tmp_path, *QUICK, f"store={s}")
    lines = job_lines(p)
    assert p.returncode == 0
    assert any(f"horizons file truncated ({size // 2} of {size} bytes); recomputing" in ln for ln in lines), lines
    verified(s, 1, capsys)


@pytest.mark.slow
def test_sigkill_mid_write_then_rerun(tmp_path, capsys):
    s = tmp_path / "s"
    p = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *QUICK, f"store={s}"], cwd=tmp_path,
                         env={**ENV, st.WRITE_DELAY_ENV: "60"}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and not [t for t in s.glob("steps/.*.tmp") if t.stat().st_size]:
            time.sleep(0.05)
        assert [t for t in s.glob("steps/.*.tmp")], "the job never started writing"
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
    rid = rid_of(*QUICK)
    held = json.loads((s / "locks" / f"{rid}.lock").read_text())  # the dead job's lock, holder written
    assert held["pid"] == p.pid and not list(s.glob("runs/*.parquet"))
    q = sweep(tmp_path, *QUICK, f"store={s}")
    assert q.returncode == 0 and len(said(q, "ok")) == 1, q.stdout + q.stderr
    verified(s, 1, capsys)


# ------------------------------------------------------------------------------------------ full disk
@pytest.fixture()
def small_disk(tmp_path):
    d = tmp_path / "disk"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (test_enospc_injected covers the writer)")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def _fill(d: Path, leave: int) -> Path:
    """Fill the file system of ``d`` until ``leave`` bytes are free (about)."""
    filler = d / "filler"
    with open(filler, "wb") as f:
        with contextlib.suppress(OSError):
            while True:
                free = os.statvfs(d).f_bavail * os.statvfs(d).f_frsize
                if free <= leave:
                    break
                f.write(bytes(min(65536, max(4096, free - leave))))
                f.flush()
    return filler


@pytest.mark.slow
@pytest.mark.parametrize("leave", [0, 36 * 1024])
def test_full_disk_fails_the_job_and_leaves_nothing_half_done(small_disk, tmp_path, capsys, leave):
    s = small_disk / "s"
    assert sweep(tmp_path, *QUICK, f"store={s}").returncode == 0
    filler = _fill(small_disk, leave)
    before = sorted((q.relative_to(s), q.stat().st_size) for q in s.rglob("*") if q.is_file())
    refused = sweep(tmp_path, *QUICK, "T=0.12", f"store={s}")  # the disk check sees it before anything runs
    assert refused.returncode == 2 and "free on its disk" in refused.stderr, refused.stdout + refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not job_lines(refused)
    assert sorted((q.relative_to(s), q.stat().st_size) for q in s.rglob("*") if q.is_file()) == before
    # a disk that fills while a job runs (another writer, an estimate too low): the job's own handling
    p = sweep(tmp_path, *QUICK, "T=0.12", f"store={s}", env={NO_DISK_CHECK: "1"})
    lines = job_lines(p)
    assert p.returncode == 1 and any("No space left on device" in ln for ln in said(p, "failed")), lines
    assert "ok 0 / cached 0 / diverged 0 / failed 1" in p.stdout, p.stdout
    assert not list((s / "locks").iterdir())                  # no lock left, empty or not
    assert list(st.Store(s).catalog().rows) == [rid_of(*QUICK)]  # the new run not committed
    verified(s, 1, capsys)
    filler.unlink()
    q = sweep(tmp_path, *QUICK, "T=0.12", f"store={s}")
    assert q.returncode == 0, q.stdout + q.stderr
    verified(s, 2, capsys)


NO_DISK_CHECK = "FPIRHC_TEST_NO_DISK_CHECK"


def test_enospc_injected_in_the_writer_and_the_lock(copy, monkeypatch, capsys):
    """Without a tmpfs: ENOSPC raised by the file writer, then by the lock's holder write."""
    s, rid = copy
    spec = prepare(QUICK + ["T=0.12"])[1][0]
    spec = _jobs.JobSpec(0, spec.overrides, spec.config, spec.run_id, str(s))
    from fpirhc.runs import batch as _batch

    real = _batch.write_tables

    def full(tables, dest, delay=0.0, own=None):
        if dest.parent.name == "horizons":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(tables, dest, delay, own)

    monkeypatch.setattr(_batch, "write_tables", full)
    out = _jobs.execute(spec)
    assert out["status"] == "failed" and "No space left" in out["error"]
    assert not list((s / "steps").glob(f"{_batch.BATCH_PREFIX}*-{os.getpid()}-*"))  # its steps file removed
    monkeypatch.setattr(_batch, "write_tables", real)

    def no_holder(d, me):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_locks, "_write_temp", no_holder)
    out = _jobs.execute(spec)
    assert out["status"] == "failed" and not (s / "locks" / f"{spec.run_id}.lock").exists()
    monkeypatch.undo()
    assert st.Store(s).catalog().get(spec.run_id) is None
    verified(s, 1, capsys)   # nothing of the failed writes is left: no run, no orphan
    assert _jobs.execute(spec)["status"] == "ok"
    verified(s, 2, capsys)


# ------------------------------------------------------------------------------------------ concurrency
@pytest.mark.slow
def test_two_concurrent_sweeps_compute_each_run_once(tmp_path, capsys):
    s = tmp_path / "s"
    args = [*QUICK, "+horizon=6,7,8", f"store={s}"]
    env = {**ENV, st.WRITE_DELAY_ENV: "0.5"}
    ps = [subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *args], cwd=tmp_path, env=env, text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT) for _ in range(2)]
    outs = [p.communicate(timeout=180)[0] for p in ps]
    assert all(p.returncode == 0 for p in ps), outs
    ok = {}
    for p, out in zip(ps, outs):
        for ln in said(out, "ok"):
            ok.setdefault(ln.split("+horizon=")[1].split()[0], []).append(p.pid)
    assert sorted(ok) == ["6", "7", "8"] and all(len(v) == 1 for v in ok.values()), (ok, outs)
    runs = st.Store(s).runs()
    assert len(runs) == 3
    for _, row in runs.iterrows():  # the sweep that said ok is the process that wrote the row
        assert [int(row["pid"])] == ok[str(int(row["horizon"]))]
    verified(s, 3, capsys)


# ------------------------------------------------------------------------------------------ locks
def test_a_lock_created_and_not_yet_written_is_not_taken(tmp_path):
    lock = tmp_path / "locks" / "abc.lock"
    lock.parent.mkdir()
    lock.touch()                                        # an older writer between create and write
    with pytest.raises(st.LockHeld, match="still writing its lock"):
        with st.Store(tmp_path).lock("abc"):
            pass
    assert lock.exists() and lock.read_bytes() == b""
    old = time.time() - _locks.UNWRITTEN_GRACE - 5      # the same, left long ago (a full disk): stale
    os.utime(lock, (old, old))
    with st.Store(tmp_path).lock("abc") as path:
        held = json.loads(path.read_text())
        assert held["pid"] == os.getpid() and held["host"] == socket.gethostname()
    assert not lock.exists() and not list(lock.parent.iterdir())


def test_lock_holders_by_pid_host_and_age(tmp_path):
    store, lock = st.Store(tmp_path), tmp_path / "locks" / "abc.lock"
    lock.parent.mkdir()
    me = {"pid": os.getpid(), "host": socket.gethostname()}
    lock.write_text(json.dumps({**me, "time": time.time()}))  # alive, on this host
    with pytest.raises(st.LockHeld, match=f"pid {os.getpid()}"):
        with store.lock("abc"):
            pass
    lock.write_text(json.dumps({**me, "time": 1.0}))         # this pid started long after: reused
    with store.lock("abc"):
        assert json.loads(lock.read_text())["time"] > 1.0
    lock.write_text(json.dumps({"pid": 1, "host": "elsewhere", "time": time.time()}))
    with pytest.raises(st.LockHeld):
        with store.lock("abc"):
            pass
    with store.lock("abc", force=True):
        pass
    assert not lock.exists()


def test_a_held_lock_is_never_empty_and_a_second_writer_is_refused(tmp_path):
    """A lock is written before it is linked into place: whoever sees it sees its holder."""
    code = ("import sys, time, fpirhc.runs.store as st\n"
            "with st.Store(sys.argv[1]).lock('abc'):\n    print('held', flush=True); time.sleep(30)\n")
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        held = json.loads((tmp_path / "locks" / "abc.lock").read_text())
        assert held["pid"] == p.pid
        with pytest.raises(st.LockHeld, match=f"pid {p.pid}"):
            with st.Store(tmp_path).lock("abc"):
                pass
    finally:
        p.kill()
        p.wait(10)
    with st.Store(tmp_path).lock("abc"):                # its holder is dead now: taken over
        pass


def test_a_sweep_takes_over_an_old_empty_lock_and_verifies(copy, tmp_path, capsys):
    s, _ = copy
    rid = rid_of(*QUICK, "T=0.13")
    lock = s / "locks" / f"{rid}.lock"
    lock.parent.mkdir(exist_ok=True)
    lock.touch()
    old = time.time() - _locks.UNWRITTEN_GRACE - 5
    os.utime(lock, (old, old))
    p = sweep(tmp_path, *QUICK, "T=0.13", f"store={s}")
    assert p.returncode == 0 and len(said(p, "ok")) == 1, p.stdout + p.stderr
    verified(s, 2, capsys)

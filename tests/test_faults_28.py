"""Fault suite, issue 28: a recompute killed or out of space, a damaged row, a file that still decodes.

Beside tests/test_faults.py (same helpers). Each test states what main did before (measured on main at
e96b3f3, see /work/notes/issue-28.md) and checks that now nothing good is lost and nothing false is kept:
the old result stays until the new one is committed, and a row or file that is not the one written is
``stale`` / ``unreadable`` / ``damaged``, never ``cached``, never left out unsaid.
"""
from __future__ import annotations

import contextlib
import errno
import os
import signal
import subprocess
import sys
import time
import warnings

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import fpirhc.store as store_cli
from fpirhc.runs import batch as _batch
from fpirhc.runs import jobs as _jobs
from fpirhc.runs import store as st
from fpirhc.runs.index import compact
from fpirhc.runs.prepare import prepare
from test_faults import ENV, QUICK, base, copy, job_lines, rid_of, said, sweep, verified  # noqa: F401


def _rewrite(path, column: str, fn):
    """Rewrite a Parquet file with ``column`` changed by ``fn`` (a fresh, valid file: page CRCs and all)."""
    t = pq.read_table(path)
    i = t.column_names.index(column)
    t = t.set_column(i, t.schema.field(i), pa.array(fn(t.column(i).to_pylist()), t.schema.field(i).type))
    pq.write_table(t, path, write_page_checksum=True)


def _verify(s, capsys, *extra) -> tuple[int, str]:
    capsys.readouterr()
    code = store_cli.main(["verify", "--store", str(s), *extra])
    return code, capsys.readouterr().out


# ------------------------------------------------------------------------------------------ recompute
@pytest.mark.slow
def test_a_forced_recompute_killed_mid_write_keeps_the_old_result_and_its_orphan_is_reported(copy, tmp_path, capsys):
    """Before (issue, v1 store): force=true deleted the good result first; a SIGKILL then left neither, and verify
    said all verified. On main's v2 batches the old row already stayed; the killed batch's committed steps file
    was not reported (only temp files older than an hour). Now: the old result stays readable and verified, the
    dead writer's files are orphans in verify, --repair removes them, and the rerun is cached."""
    s, rid = copy
    before = st.Store(s).run_row(rid)
    # the writer pauses this long in the middle of each file: the steps file is committed after one pause, and the
    # kill must land within the horizons file's pause, which this loop (polling every 50 ms) sees begin; 6 s is
    # 120 polls of margin, a stall of seconds on a loaded machine included (the test waits one pause for the steps
    # file: 60 s, then 20 s, made it the suite's longest wait)
    p = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *QUICK, "force=true", f"store={s}"], cwd=tmp_path,
                         env={**ENV, st.WRITE_DELAY_ENV: "6"}, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 600
        while time.time() < deadline and not [t for t in s.glob("horizons/.*.tmp") if t.stat().st_size]:
            assert p.poll() is None, "the sweep ended before writing"
            time.sleep(0.05)
        assert list(s.glob("horizons/.*.tmp")), "the recompute never started writing"
        os.killpg(p.pid, signal.SIGKILL)  # its steps file is committed, its horizons file half written
        p.wait(10)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
    store = st.Store(s)
    after = store.run_row(rid)
    assert after["finished"] == before["finished"] and after["rms_error"] == before["rms_error"]  # the old one
    assert store.check(rid, st.code_fingerprint()) == (True, "")
    code, out = _verify(s, capsys)
    assert code == 1 and "0 of 1 runs damaged" in out, out
    lost = [ln for ln in out.splitlines() if ln.startswith("orphan")]
    assert any("steps/" in ln for ln in lost) and any("horizons/." in ln for ln in lost), out
    code, out = _verify(s, capsys, "--repair")
    assert code == 0 and "all 1 runs verified" in out, out
    for lock in (s / "locks").glob("*.lock"):
        lock.unlink()  # the killed job's lock (a rerun takes it over; verified() wants none)
    verified(s, 1, capsys)
    q = sweep(tmp_path, *QUICK, f"store={s}", timeout=900)
    assert len(said(q, "cached")) == 1, q.stdout + q.stderr


def test_a_recompute_out_of_space_at_any_file_keeps_the_old_result(copy, monkeypatch, capsys):
    """ENOSPC at each of the three files of a forced recompute's batch: the job fails, saying so, the old result
    stays (cached and verified), and nothing of the failed batch is left (no orphan). Before: the same on main's
    v2 store (measured); on the issue's v1 store force=true deleted the result first."""
    s, rid = copy
    spec = prepare(QUICK)[1][0]
    spec = _jobs.JobSpec(0, spec.overrides, spec.config, spec.run_id, str(s), force=True)
    before = st.Store(s).run_row(rid)
    real = _batch.write_tables
    for full_at in ("steps", "horizons", "runs"):
        def full(tables, dest, delay=0.0, own=None, _at=full_at):
            if dest.parent.name == _at:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(tables, dest, delay, own)

        monkeypatch.setattr(_batch, "write_tables", full)
        out = _jobs.execute(spec)
        assert out["status"] == "failed" and "No space left" in out["error"], (full_at, out)
        monkeypatch.setattr(_batch, "write_tables", real)
        store = st.Store(s)
        assert store.run_row(rid)["finished"] == before["finished"], full_at
        assert store.check(rid, st.code_fingerprint()) == (True, ""), full_at
        assert store_cli.orphans(s) == [], full_at
    verified(s, 1, capsys)


# ------------------------------------------------------------------------------------------ row checksums
def test_a_changed_value_in_a_runs_row_is_damaged_never_cached(copy, tmp_path, capsys):
    """Before: rms_error rewritten (1.3625 -> 1.2999 in the issue; a valid file, CRCs and all) passed verify
    ("all 1 runs verified", exit 0) and the rerun said cached. Now the row's checksum does not match: verify
    names it, the rerun recomputes it (stale, saying why), and afterwards it verifies and is cached."""
    s, rid = copy
    f = next((s / "runs").glob("*.parquet"))
    good = st.Store(s).run_row(rid)["rms_error"]
    _rewrite(f, "rms_error", lambda v: [x * 0.954 for x in v])
    assert st.Store(s).run_row(rid)["rms_error"] != good
    ok, why = st.Store(s).check(rid, st.code_fingerprint())
    assert not ok and "runs row damaged" in why
    code, out = _verify(s, capsys)
    assert code == 1 and f"damaged  run {rid}: runs row damaged" in out, out
    p = sweep(tmp_path, *QUICK, f"store={s}", timeout=900)
    assert p.returncode == 0 and not said(p, "cached") and len(said(p, "ok")) == 1, p.stdout + p.stderr
    assert any("stale" in ln and "runs row damaged" in ln for ln in job_lines(p)), job_lines(p)
    assert st.Store(s).run_row(rid)["rms_error"] == pytest.approx(good, rel=0, abs=0)
    verified(s, 1, capsys)


def test_a_changed_value_in_an_index_segment_is_caught_too(copy, capsys):
    """The runs index holds copies of the rows: a copy that differs from what was written is damaged as well
    (before: the index was trusted as long as its runs file was unchanged)."""
    s, rid = copy
    compact(s)
    seg = next((s / "index").glob("seg-*.parquet"))
    t = pq.read_table(seg)
    meta = t.schema.metadata
    i = t.column_names.index("rms_error")
    t = t.set_column(i, t.schema.field(i), pa.array([x + 1e-9 for x in t.column(i).to_pylist()], pa.float64()))
    pq.write_table(t.replace_schema_metadata(meta), seg, write_page_checksum=True)
    ok, why = st.Store(s).check(rid, st.code_fingerprint())
    assert not ok and "runs row damaged" in why
    code, out = _verify(s, capsys)
    assert code == 1 and "runs row damaged" in out, out
    code, out = _verify(s, capsys, "--repair")  # recomputed through the job path, the damaged copy gone
    assert code == 0 and f"repaired: run {rid} ok" in out and "all 1 runs verified" in out, out
    verified(s, 1, capsys)


def test_a_horizons_file_that_still_decodes_is_unreadable_in_the_summary(copy, capsys):
    """Before: two eigenvalue rows changed in a horizons file that still decodes: the summary's check counted it
    readable (n_unreadable 0). Now its SHA-256 and its run's slice checksum do not match: the summary says
    unreadable, a read of its horizons leaves the run out with a warning naming it, verify names it."""
    from fpirhc.results.load import UNREADABLE, check_files

    s, rid = copy
    f = st.Store(s).data_file("horizons", rid)
    _rewrite(f, "eigenvalues", lambda v: [[x * 2 for x in e] if i in (1, 2) and e else e for i, e in enumerate(v)])
    pq.read_table(f)  # it decodes
    runs = check_files(st.Store(s).runs(), s)
    row = runs.set_index("run_id").loc[rid]
    assert row["status"] == UNREADABLE and "horizons file damaged" in row["error"], row["error"]
    with pytest.warns(UserWarning, match=f"leaving out the rows of run\\(s\\) {rid}"):
        h = st.Store(s).horizons(run_ids=[rid])
    assert len(h) == 0
    code, out = _verify(s, capsys)
    assert code == 1 and f"damaged  run {rid}: horizons file damaged" in out, out


def test_an_unreadable_runs_file_is_counted_not_dropped(copy, capsys):
    """Before: a damaged runs file dropped its run from the summary with only a warning on stderr. Now its
    runs (as the index last saw them) are in the summary as unreadable, with the reason."""
    from fpirhc.results.load import UNREADABLE, check_files
    from fpirhc.results.summary import main as summary_main

    s, rid = copy
    compact(s)
    f = next((s / "runs").glob("*.parquet"))
    os.truncate(f, f.stat().st_size // 2)  # its footer gone: it cannot be read at all
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runs = check_files(st.Store(s).runs(), s)
        assert list(runs["run_id"]) == [rid] and runs["status"].tolist() == [UNREADABLE], runs
        assert "unreadable" in runs["error"].iloc[0]
        capsys.readouterr()
        assert summary_main(["summary", "--store", str(s), "--by", "scenario", "--format", "csv"]) == 0
    out = capsys.readouterr()
    assert "n_unreadable" in out.out and ",1" in out.out.splitlines()[1], out.out
    assert f"run {rid} is unreadable" in out.err


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("args,msg", [
    (["hydra.launcher.n_jobs=1000000"], "hydra.launcher.n_jobs=1000000 is more workers than this machine can run"),
    (["T=1e12"], "T=1e+12 with dt=0.001"),
    (["+horizon=100000", "T=200"], "horizon=100000"),
    (["tracking.Lambda=1e300"], "tracking.Lambda=1e+300"),
    (["optimizer.iterations=100000000", "T=6"], "optimizer.iterations=100000000"),
    (["plant.k=[10,15,99]"], "plant.k has 3 entries"),
])
def test_a_run_that_cannot_fit_is_refused_before_anything_starts(copy, tmp_path, args, msg):
    """Before: n_jobs=1000000 forked until the process limit; T=1e12, horizon=100000 and Lambda=1e300 died with
    MemoryError / OverflowError (exit 1, a failed row); iterations=1e8 never finished. Now: exit 2, one line
    naming the key, the store unchanged."""
    s, _ = copy
    before = sorted(p.relative_to(s).as_posix() for p in s.rglob("*"))
    p = sweep(tmp_path, *QUICK, *args, f"store={s}", timeout=600)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and msg in err[0], (p.returncode, p.stderr)
    assert sorted(x.relative_to(s).as_posix() for x in s.rglob("*")) == before


def test_a_store_that_cannot_be_made_is_one_line_exit_2(tmp_path):
    """Before: store=/proc/nope gave a traceback and exit 1 (root passes the permission bits)."""
    p = sweep(tmp_path, *QUICK, "store=/proc/nope", timeout=600)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and "store=/proc/nope cannot be written" in err[0], p.stderr
    assert "Traceback" not in p.stdout + p.stderr


@pytest.mark.parametrize("name", ["p é", "p,comma", "it's [x]"])
def test_store_paths_with_spaces_commas_and_non_ascii_work_quoted(tmp_path, name):
    """An unquoted value Hydra cannot parse says how to quote it (before: Hydra's LexerNoViableAltException
    alone); quoted as fpirhc.runs.quoting.quoted quotes it (what paper --out now does), the run lands there."""
    from fpirhc.runs.prepare import prepare as _prepare
    from fpirhc.runs.quoting import quoted

    target = tmp_path / name
    job = _prepare([*QUICK, f"store={quoted(target)}"])[1][0]
    assert job.options["store"] == str(target)
    if name == "p é":
        p = sweep(tmp_path, *QUICK, f"store={target}", timeout=600)
        assert p.returncode == 2 and f"store='{target}'" in p.stderr, p.stderr
    p = sweep(tmp_path, *QUICK, f"store={quoted(target)}", timeout=900)
    assert p.returncode == 0 and len(said(p, "ok")) == 1, p.stdout + p.stderr
    assert len(st.Store(target).runs()) == 1

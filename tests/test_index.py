"""The store's compacted runs index (fpirhc.runs.index): equivalence, killed before compaction, stale index,
concurrent writers and compactions, filters pushed down, steps through pyarrow.dataset, the compact command."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import fpirhc
from fpirhc.bench.store_bench import _base_result, build_store, synthetic_rows
from fpirhc.runs import index as ix
from fpirhc.runs import store as st

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "FPIRHC_NUMBA": "0", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
ENV.pop(st.STORE_ENV, None)


@pytest.fixture(scope="module")
def base():
    return _base_result(20)


def file_by_file(path) -> pd.DataFrame:
    """Independent reference: every runs file read with pyarrow, concatenated in pandas, each run id's newest
    row kept (the one committed last: the readers' rule for a run committed twice)."""
    files = sorted((Path(path) / "runs").glob("[!.]*.parquet"), key=lambda p: ("-" in p.stem, p.stem))
    frames = [pq.read_table(p).to_pandas() for p in files]  # in commit order: first-layout files, then batches
    if not frames:
        return pd.DataFrame({"run_id": []})
    df = pd.concat(frames, ignore_index=True, sort=False)
    df = df.drop_duplicates("run_id", keep="last")
    return df.sort_values("run_id").reset_index(drop=True)


def same_runs(got: pd.DataFrame, want: pd.DataFrame):
    assert got.run_id.tolist() == want.run_id.tolist()
    assert set(got.columns) == set(want.columns)
    for c in ("status", "horizon", "optimizer.A", "rms_error", "started", "pid", "code"):
        if c in want:
            assert got[c].tolist() == want[c].tolist(), c


def index_rows(path) -> int:
    t = ix.read_index(path)
    return 0 if t is None else t.num_rows


def test_compacted_read_equals_the_file_by_file_read(tmp_path, base):
    build_store(tmp_path, 40, result=base, batch=10)
    assert len(ix.scan_runs(tmp_path)) == 4  # four batches of ten
    uncompacted = st.read_runs(tmp_path)
    assert not ix.segments(tmp_path)
    r = ix.compact(tmp_path)
    assert r["rows"] == 40 and r["read"] == 4 and not r["unchanged"]
    assert index_rows(tmp_path) == 40 and len(ix.segments(tmp_path)) == 1
    compacted = st.read_runs(tmp_path)
    same_runs(compacted, file_by_file(tmp_path))
    pd.testing.assert_frame_equal(compacted, uncompacted)
    assert compacted["plant.m"].iloc[0] == (1.0, 2.0)  # list columns still come back as tuples
    # a second compaction with nothing new leaves the segment as it is
    before = ix.segments(tmp_path)[0].stat().st_mtime_ns
    assert ix.compact(tmp_path)["unchanged"] and ix.segments(tmp_path)[0].stat().st_mtime_ns == before


def test_runs_written_after_compaction_are_read_too(tmp_path, base):
    """A sweep killed before its compaction: its committed runs are newer than the index and still read; the
    next compaction only reads what is new (a segment of its own)."""
    build_store(tmp_path, 20, result=base, batch=5)
    ix.compact(tmp_path)
    build_store(tmp_path, 30, start=20, result=base, batch=5)  # 10 more, no compaction
    runs = st.read_runs(tmp_path)
    assert len(runs) == 30
    same_runs(runs, file_by_file(tmp_path))
    assert len(st.read_runs(tmp_path, where={"horizon": 6})) == len([i for i in range(30) if i % 4 == 0])
    r = ix.compact(tmp_path)
    assert (r["reused"], r["read"], r["rows"]) == (20, 2, 30) and len(ix.segments(tmp_path)) == 2


def test_segments_are_merged_when_there_are_many(tmp_path, base):
    """Compaction is incremental (a small segment per call) and merges the smallest segments beyond
    MAX_SEGMENTS, so the index stays a few files whatever the number of sweeps."""
    for k in range(ix.MAX_SEGMENTS + 3):
        build_store(tmp_path, 3 * (k + 1), start=3 * k, result=base, batch=3)
        ix.compact(tmp_path)
        assert len(ix.segments(tmp_path)) <= ix.MAX_SEGMENTS
    assert index_rows(tmp_path) == 3 * (ix.MAX_SEGMENTS + 3)
    same_runs(st.read_runs(tmp_path), file_by_file(tmp_path))


def test_stale_index_rows_are_never_returned(tmp_path, base):
    build_store(tmp_path, 12, result=base, batch=1)
    ix.compact(tmp_path)
    items = list(synthetic_rows(0, 12, base))
    store = st.Store(tmp_path)
    files = {rid: row["_file"] for rid, row in store.catalog().rows.items()}
    # a run recomputed after compaction: the new row wins over the index's
    _, rid, row = items[3]
    with store.lock(rid):
        store.write(rid, {**row, "rms_error": 123.0, "status": "diverged"}, base.steps, base.horizons)
    # runs whose runs file was deleted: gone from the index's answer too
    for i in (5, 7):
        (tmp_path / "runs" / f"{files[items[i][1]]}.parquet").unlink()
    runs = st.read_runs(tmp_path).set_index("run_id")
    assert len(runs) == 10 and items[5][1] not in runs.index and items[7][1] not in runs.index
    assert runs.loc[rid, "rms_error"] == 123.0 and runs.loc[rid, "status"] == "diverged"
    assert st.read_runs(tmp_path, status="diverged").run_id.tolist().count(rid) == 1
    same_runs(st.read_runs(tmp_path), file_by_file(tmp_path))
    r = ix.compact(tmp_path)
    # the recomputed run's old file is superseded: removed; the index holds the 10 runs once each
    assert r["removed"] == 1 and not (tmp_path / "runs" / f"{files[rid]}.parquet").exists()
    same_runs(st.read_runs(tmp_path), file_by_file(tmp_path))
    assert index_rows(tmp_path) == 10


def test_unreadable_or_foreign_index_is_ignored_with_a_warning(tmp_path, base):
    build_store(tmp_path, 6, result=base, batch=2)
    want = file_by_file(tmp_path)
    seg = tmp_path / "index" / "seg-garbage.parquet"
    seg.parent.mkdir(parents=True, exist_ok=True)
    seg.write_bytes(b"PAR1 garbage")
    with pytest.warns(UserWarning, match="unreadable runs index"):
        same_runs(st.read_runs(tmp_path), want)
    pq.write_table(pq.read_table(st.Store(tmp_path).files("runs")[0]), seg)  # no marker
    with pytest.warns(UserWarning, match="unknown format"):
        same_runs(st.read_runs(tmp_path), want)
    with pytest.warns(UserWarning):
        ix.compact(tmp_path)  # rebuilt from the files, the foreign segment removed
    assert not seg.exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        same_runs(st.read_runs(tmp_path), want)


def test_runs_typed_unlike_the_others_are_read_from_their_files(tmp_path, base):
    build_store(tmp_path, 5, result=base, batch=5)
    _, rid, row = next(synthetic_rows(99, 100, base))
    store = st.Store(tmp_path)
    store.write(rid, {**row, "rms_error": "not a number"}, base.steps, base.horizons)  # a str where others have floats
    r = ix.compact(tmp_path)
    assert r["rows"] == 5 and r["left_out"] == 1
    runs = st.read_runs(tmp_path).set_index("run_id")
    assert len(runs) == 6 and runs.loc[rid, "rms_error"] == "not a number"


def test_where_filters_in_arrow_equal_the_pandas_filters(tmp_path, base):
    build_store(tmp_path, 40, result=base)
    ix.compact(tmp_path)
    full = st.read_runs(tmp_path)
    a_values = sorted(full["optimizer.A"])[::3]
    cases = [({"horizon": 6}, full.horizon == 6),
             ({"horizon": [8, 20], "status": "ok"}, full.horizon.isin([8, 20]) & (full.status == "ok")),
             ({"optimizer.A": a_values}, full["optimizer.A"].isin(a_values)),
             ({"horizon": 6.0}, full.horizon == 6),                      # an int column, a float value
             ({"horizon": 6.5}, full.horizon == 6.5),                    # no run
             ({"plant.m": (1.0, 2.0)}, pd.Series(True, index=full.index)),  # a tuple: list column, in pandas
             ({"scenario": ["fig9", "nope"]}, full.scenario == "fig9")]
    for where, mask in cases:
        got = st.read_runs(tmp_path, where=where)
        assert got.run_id.tolist() == full[mask].run_id.tolist(), where
    with pytest.raises(KeyError, match="did you mean 'horizon'"):
        st.read_runs(tmp_path, where={"horizn": 6})


def test_steps_and_horizons_through_the_dataset_keep_run_order_and_union_columns(tmp_path, base):
    build_store(tmp_path, 8, result=base, batch=3)
    free = fpirhc.simulate("free_coupled", T=0.02)  # no horizons, other steps columns
    rid = st.run_id(free.config)
    store = st.Store(tmp_path)
    store.write(rid, st.result_row(free.config, free, status="ok"), free.steps, free.horizons)
    ids = st.read_runs(tmp_path).run_id.tolist()
    steps = st.read_steps(tmp_path)
    assert steps.run_id.drop_duplicates().tolist() == ids                 # runs in run id order
    want = pd.concat([pq.read_table(store.data_file("steps", r), filters=[("run_id", "=", r)]).to_pandas()
                      for r in ids], ignore_index=True, sort=False)
    assert set(steps.columns) == set(want.columns)
    pd.testing.assert_frame_equal(steps[list(want.columns)], want, check_dtype=False)  # rows in file order
    some = ids[2:5][::-1]
    assert st.read_steps(tmp_path, run_ids=some).run_id.drop_duplicates().tolist() == some  # the order asked
    hz = st.read_horizons(tmp_path, where={"scenario": "fig9"})
    assert hz.run_id.nunique() == 8 and isinstance(hz.eigenvalues.iloc[0], np.ndarray)
    assert st.read_horizons(tmp_path, run_ids=[rid]).empty


def _writer_code(path, start, stop):
    return (f"from fpirhc.bench.store_bench import build_store\n"
            f"build_store({str(path)!r}, {stop}, start={start}, steps_rows=20, threads=1)\n")


def test_concurrent_writers_and_compactions_stay_consistent(tmp_path, base):
    """Two processes write runs while this one compacts and reads in a loop: every read holds every run
    committed before it started, never a duplicate; at the end index and files agree exactly."""
    build_store(tmp_path, 5, result=base)
    procs = [subprocess.Popen([sys.executable, "-c", _writer_code(tmp_path, a, b)], env=ENV)
             for a, b in ((5, 45), (45, 85))]
    reads = 0
    try:
        while any(p.poll() is None for p in procs) or reads < 3:
            before = set(file_by_file(tmp_path).run_id)  # the runs committed before this read
            if reads % 2:
                ix.compact(tmp_path)
            ids = st.read_runs(tmp_path).run_id.tolist()
            assert len(ids) == len(set(ids)) and before <= set(ids)
            reads += 1
    finally:
        for p in procs:
            p.wait(120)
    assert all(p.returncode == 0 for p in procs)
    same_runs(st.read_runs(tmp_path), file_by_file(tmp_path))
    assert ix.compact(tmp_path)["rows"] == 85
    same_runs(st.read_runs(tmp_path), file_by_file(tmp_path))


def test_compact_command(tmp_path, base):
    build_store(tmp_path / "s", 4, result=base)
    p = subprocess.run([sys.executable, "-m", "fpirhc.store", "compact", "--store", str(tmp_path / "s")],
                       capture_output=True, text=True, env=ENV)
    assert p.returncode == 0 and "4 runs" in p.stdout, p.stdout + p.stderr
    assert index_rows(tmp_path / "s") == 4
    p = subprocess.run([sys.executable, "-m", "fpirhc.store", "compact", "--store", str(tmp_path / "none")],
                       capture_output=True, text=True, env=ENV)
    assert p.returncode == 2 and "not a store" in p.stderr and not (tmp_path / "none").exists()


@pytest.mark.slow
def test_a_sweep_killed_before_compaction_is_still_read(tmp_path):
    """SIGKILL a sweep after some of its jobs committed: no index rebuild ran, the runs are read anyway."""
    quick = ["scenario=fig9", "T=0.3", "optimizer.iterations=1", "hydra/launcher=serial"]
    p = subprocess.run([sys.executable, "-m", "fpirhc.sweep", "+horizon=6,8", *quick], cwd=tmp_path, env=ENV,
                       capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    store = tmp_path / "results"
    indexed = set(ix.read_index(store).column("run_id").to_pylist())
    assert len(indexed) == 2
    proc = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", "+horizon=10,12,14,16,18,20", *quick],
                            cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.time() + 180
        while time.time() < deadline and len(ix.scan_runs(store)) < 3:
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    on_disk = set(ix.scan_runs(store))
    assert len(on_disk) >= 3 and len(on_disk) < 8, "the sweep was not killed mid-way"
    assert set(ix.read_index(store).column("run_id").to_pylist()) == indexed  # not compacted
    runs = st.read_runs(store)
    assert len(runs) == len(on_disk) and set(runs.status) == {"ok"}  # the serial launcher: a batch a run


@pytest.mark.slow
def test_two_sweeps_into_one_store_at_once(tmp_path):
    """Two sweeps with an overlapping config run concurrently into one store: every run lands once, both
    end cleanly (the shared run: computed by one, cached or locked for the other), index and files agree."""
    quick = ["scenario=fig9", "T=0.5", "optimizer.iterations=1", "store=s"]
    procs = [subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", h, *quick, f"hydra.sweep.dir=m{i}"],
                              cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i, h in enumerate(("+horizon=6,8,10", "+horizon=10,12,14"))]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    runs = st.read_runs(tmp_path / "s")
    assert sorted(runs.horizon) == [6, 8, 10, 12, 14] and set(runs.status) == {"ok"}
    assert all("/ failed 0" in o for o in outs)
    same_runs(runs, file_by_file(tmp_path / "s"))
    # the last compaction of the two may have run before the other sweep's last commit: readers still see all
    assert ix.compact(tmp_path / "s")["rows"] == 5
    st.Store(tmp_path / "s").catalog()
    assert sorted(ix.read_index(tmp_path / "s").column("horizon").to_pylist()) == [6, 8, 10, 12, 14]
    assert not list((tmp_path / "s").rglob("*.tmp")) and not list((tmp_path / "s" / "locks").iterdir())

"""The runner and store at study size (issue 22): one catalog per store and process, rows made only when asked
for (one at a time, then all at once), each checked against its own checksum either way; a rewritten index segment
read again; the runs frame's list columns converted in Arrow equal to the per-cell conversion; chunks sized by the
jobs' simulation, not by a one-job chunk's commit."""
from __future__ import annotations

import os
import warnings

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fpirhc.bench.store_bench import build_store
from fpirhc.runs import catalog as cat
from fpirhc.runs import index as ix
from fpirhc.runs import store as st
from fpirhc.runs import tables
from fpirhc.runs.jobs import JobSpec, execute_chunk
from fpirhc.runs.scenarios import scenario_config
from store_checks import base, fresh, reference_rows  # noqa: F401 - fixtures and the reference (tests/ helper)


def counting(monkeypatch, module, name):
    calls = []
    real = getattr(module, name)

    def wrapped(*a, **k):
        calls.append(a)
        return real(*a, **k)
    monkeypatch.setattr(module, name, wrapped)
    return calls


def test_stores_of_one_folder_share_one_catalog_read_once(tmp_path, base, fresh, monkeypatch):
    build_store(tmp_path / "s", 30, result=base, batch=10, steps_rows=20, threads=1)
    ix.compact(tmp_path / "s")
    reads = counting(monkeypatch, cat, "read_runs_table")
    a = st.Store(tmp_path / "s").catalog()
    b = st.Store(str(tmp_path / "s") + "/").catalog()
    (tmp_path / "link").symlink_to(tmp_path / "s")
    c = st.Store(tmp_path / "link").catalog()
    assert a is b is c and len(reads) == 1
    assert len(a) == 30 and set(a.rows) == set(reference_rows(tmp_path / "s"))
    # a new batch is read alone (no full read); a compaction (new segments) makes it read everything again
    build_store(tmp_path / "s", 35, start=30, result=base, batch=5, steps_rows=20, threads=1)
    assert len(st.Store(tmp_path / "s").catalog()) == 35 and len(reads) == 1
    ix.compact(tmp_path / "s")
    assert len(st.Store(tmp_path / "s").catalog()) == 35 and len(reads) == 2


def test_rows_are_made_when_asked_one_by_one_then_all_at_once(tmp_path, base, fresh, monkeypatch):
    n = cat._Rows.ONE_BY_ONE + 40
    build_store(tmp_path, n, result=base, batch=25, steps_rows=20, threads=1)
    ix.compact(tmp_path)
    want = reference_rows(tmp_path)
    made = counting(monkeypatch, cat, "_rows_of")
    rows = st.Store(tmp_path).catalog().rows
    assert made == [] and len(rows) == n and set(rows) == set(want)  # nothing made for the listing
    ids = sorted(want)
    for k, rid in enumerate(ids[:cat._Rows.ONE_BY_ONE]):
        row = rows[rid]
        assert {c: row[c] for c in cat.KEY_COLUMNS} == {c: want[rid].get(c) for c in cat.KEY_COLUMNS}
        assert "_row_damage" not in row
        assert len(made) == k + 1 and made[-1][0].num_rows == 1  # one row made per row asked for
    assert rows[ids[0]] is rows[ids[0]] and len(made) == cat._Rows.ONE_BY_ONE  # asked again: not made again
    row = rows[ids[-1]]  # one more: every row at once
    assert len(made) == cat._Rows.ONE_BY_ONE + 1 and made[-1][0].num_rows == n
    assert {c: row[c] for c in cat.KEY_COLUMNS} == {c: want[ids[-1]].get(c) for c in cat.KEY_COLUMNS}
    assert all(rows[r]["status"] == want[r]["status"] for r in ids) and len(made) == cat._Rows.ONE_BY_ONE + 1
    assert rows.get("no-such-run") is None and "no-such-run" not in rows


@pytest.mark.parametrize("one_by_one", [cat._Rows.ONE_BY_ONE, 0], ids=["alone", "in-bulk"])
def test_a_damaged_row_is_found_whether_made_alone_or_in_bulk(tmp_path, base, fresh, monkeypatch, one_by_one):
    monkeypatch.setattr(cat._Rows, "ONE_BY_ONE", one_by_one)
    build_store(tmp_path, 20, result=base, batch=20, steps_rows=20, threads=1)
    f = next((tmp_path / "runs").glob("*.parquet"))
    t = pq.read_table(f)
    i = t.column_names.index("rms_error")
    vals = t.column(i).to_pylist()
    vals[7] = vals[7] * 0.954  # a valid file (CRCs and all), one value changed, its row_check kept
    pq.write_table(t.set_column(i, t.schema.field(i), pa.array(vals, pa.float64())), f, write_page_checksum=True)
    rows = st.Store(tmp_path).catalog().rows
    bad = t.column("run_id")[7].as_py()
    assert "checksum" in rows[bad]["_row_damage"]
    good = [r for r in t.column("run_id").to_pylist() if r != bad]
    assert not any("_row_damage" in rows[r] for r in good)
    ok, why = st.Store(tmp_path).check(bad)
    assert not ok and "runs row damaged" in why


def test_a_rewritten_index_segment_is_read_again(tmp_path, base, fresh):
    build_store(tmp_path, 10, result=base, batch=10, steps_rows=20, threads=1)
    ix.compact(tmp_path)
    s = st.Store(tmp_path)
    rid = sorted(s.catalog().rows)[3]
    assert s.check(rid) == (True, "")
    seg = next((tmp_path / "index").glob("seg-*.parquet"))
    t = pq.read_table(seg)
    i = t.column_names.index("rms_error")
    vals = [x + (1e-9 if r == rid else 0.0) for x, r in zip(t.column(i).to_pylist(), t.column("run_id").to_pylist())]
    t = t.set_column(i, t.schema.field(i), pa.array(vals, pa.float64()))
    pq.write_table(t.replace_schema_metadata(pq.read_schema(seg).metadata), seg, write_page_checksum=True)
    ok, why = st.Store(tmp_path).check(rid)  # the same shared catalog: it sees the segment changed
    assert not ok and "runs row damaged" in why


def per_cell(table: pa.Table) -> pd.DataFrame:
    """Independent reference for the list columns: pandas' conversion, each ndarray cell made a tuple of floats."""
    df = table.to_pandas()
    for f in table.schema:
        if pa.types.is_list(f.type):
            df[f.name] = [tuple(float(x) for x in v) if isinstance(v, np.ndarray) else v for v in df[f.name]]
    return df


def test_runs_frame_list_columns_equal_the_per_cell_conversion():
    rng = np.random.default_rng(3)
    n = 50
    ragged = [None if i % 7 == 3 else list(rng.standard_normal(i % 4)) for i in range(n)]
    table = pa.table({
        "run_id": pa.array([f"r{(i * 37) % n:03d}" for i in range(n)]),
        "status": pa.array(["ok"] * n),
        "plant.m": pa.array([[1.0, 2.0 + i] for i in range(n)], pa.list_(pa.float64())),
        "q0_offset": pa.array(ragged, pa.list_(pa.float64())),
        "counts": pa.array([[i, i + 1, i + 2] for i in range(n)], pa.list_(pa.int64())),
        "empty": pa.array([[] for _ in range(n)], pa.list_(pa.float64())),
        "rms_error": pa.array(rng.standard_normal(n)),
    })
    got = tables.runs_frame(table)
    want = per_cell(table)
    assert list(got.columns) == ["run_id", "status", "plant.m", "q0_offset", "counts", "empty", "rms_error"]
    for c in want.columns:
        assert got[c].tolist() == want[c].tolist(), c
    assert got["counts"].iloc[0] == (0.0, 1.0, 2.0) and isinstance(got["counts"].iloc[0][0], float)
    assert got["q0_offset"].iloc[3] is None and got["empty"].iloc[0] == ()
    # sorted in Arrow (one table) equals pandas' stable sort; with a leftover table, sorted in pandas
    srt = tables.runs_frame(table, sort=True)
    ref = want.sort_values("run_id", kind="stable").reset_index(drop=True)
    for c in ref.columns:
        assert srt[c].tolist() == ref[c].tolist(), c
    two = tables.runs_frame(table.slice(0, 20), [table.slice(20)], sort=True)
    for c in ref.columns:
        assert two[c].tolist() == ref[c].tolist(), c


def test_steps_of_a_store_with_summary_runs_skip_them_without_a_warning(tmp_path, base):
    build_store(tmp_path, 6, result=base, batch=6, steps_rows=20, threads=1)
    cfg = scenario_config("fig9", T=0.02)
    rid = st.run_id(cfg)
    out = execute_chunk([JobSpec(0, [], cfg, rid, str(tmp_path), record="summary")])
    assert out[0]["status"] == "ok"
    ix.compact(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # before: "run ... has no steps file" (its null checksum read as NaN)
        steps = st.read_steps(tmp_path)
    assert rid not in set(steps.run_id) and steps.run_id.nunique() == 6


def test_chunks_grow_when_commits_are_slow(tmp_path, monkeypatch):
    """Before: a one-job chunk reported its whole time (its commit's fsyncs included) as the job's, so with commits
    slower than half the chunk target every chunk stayed one job (a 10,000-job sweep on a busy disk: 10,000
    batches). Now the pool sizes chunks by the jobs' simulation time; the chunk's total is ``chunk_time``."""
    from fpirhc.runs import launcher as L
    from fpirhc.runs import pool

    delay = 0.6 * pool.CHUNK_SECONDS  # a commit alone costs more than half a chunk's target
    cfg = scenario_config("fig9", T=0.02, **{"optimizer.iterations": 1})
    execute_chunk([JobSpec(0, [], cfg, st.run_id(cfg), str(tmp_path / "warm"))])  # kernels loaded in this process
    monkeypatch.setenv(st.WRITE_DELAY_ENV, str(delay))
    one = execute_chunk([JobSpec(0, [], cfg, st.run_id(cfg), str(tmp_path / "one"))])[0]
    assert one["status"] == "ok" and one["chunk_time"] >= delay > one["wall_time"] > 0
    n = 40
    specs = []
    for i in range(n):
        c = scenario_config("fig9", T=0.02, **{"optimizer.iterations": 1, "cost.M": 1.0 + i})
        specs.append(JobSpec(i, [f"cost.M={1.0 + i}"], c, st.run_id(c), str(tmp_path / "many")))
    out = L.run_specs(specs, n_jobs=2, backend="fork", progress=False)
    L.shutdown()
    assert len(out) == n and {o["status"] for o in out.values()} == {"ok"}
    batches = len(list((tmp_path / "many" / "runs").glob("[!.]*.parquet")))
    # before: 40 batches of one job. Now the first 2 x workers chunks are one job each (no cost known yet), then
    # chunks of several, down to a share of what is left (9, 6, 4, ... so the workers finish together): ~17
    assert batches <= n // 2, batches


def test_a_cached_rerun_loads_no_numba(tmp_path):
    """The driver loads numba only to warm the kernels up before jobs run (before: composing a config imported
    the Jacobian module and numba with it, ~0.4-0.9 s of every sweep's start, a cached rerun's included)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "MPLBACKEND": "Agg"}
    env.pop(st.STORE_ENV, None)
    args = [sys.executable, "-X", "importtime", "-m", "fpirhc.sweep", "scenario=fig9", "T=0.02", "+horizon=6,8",
            "optimizer.iterations=1", f"store={tmp_path / 's'}", f"hydra.sweep.dir={tmp_path / 'mr'}",
            "hydra.launcher.n_jobs=2"]
    first = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0 and "ok 2 / cached 0" in first.stdout, first.stdout + first.stderr
    again = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0 and "ok 0 / cached 2" in again.stdout, again.stdout + again.stderr
    imported = {ln.rsplit("|", 1)[-1].strip() for ln in again.stderr.splitlines() if ln.startswith("import time:")}
    assert "fpirhc.runs.sweep" in imported and "numba" not in imported
    assert "numba" in {ln.rsplit("|", 1)[-1].strip() for ln in first.stderr.splitlines()
                       if ln.startswith("import time:")}  # the first sweep ran jobs: it did load it


def test_the_warm_up_marker_is_per_checkout_where_numba_keeps_a_copy_per_path(tmp_path, monkeypatch):
    """Where numba keeps the kernels compiled from each source path apart (numba < 0.68: ``SHARED`` False), a
    second checkout of the same sources is not warm because the first one is (before: one marker per folder,
    so every worker of the second checkout compiled the same kernels). Where they are shared: one marker."""
    from fpirhc.runs import warm

    monkeypatch.setattr("fpirhc.method._cache.CACHE_DIR", str(tmp_path))
    monkeypatch.setattr("fpirhc.method._cache.SHARED", False)
    here = warm._marker()
    assert here.parent == tmp_path and here.name.startswith("warmed-up-") and not warm.kernels_cached()
    here.touch()
    assert warm.kernels_cached()
    monkeypatch.setattr(warm, "__file__", str(tmp_path / "other-checkout" / "fpirhc" / "runs" / "warm.py"))
    other = warm._marker()
    assert other.parent == tmp_path and other != here and not warm.kernels_cached()
    monkeypatch.setattr("fpirhc.method._cache.SHARED", True)
    assert warm._marker() == tmp_path / "warmed-up"


_CALL_KERNEL = """
import sys
sys.path.insert(0, sys.argv[1])
import fpirhc
from fpirhc.method import _cache
from fpirhc.method._compile import ipow
assert ipow(2.0, 3.0) == 8.0
s = ipow.stats
print(fpirhc.__file__, _cache.CACHE_DIR, sum(s.cache_hits.values()), sum(s.cache_misses.values()))
"""


@pytest.mark.skipif(not __import__("fpirhc.method._cache", fromlist=["SHARED"]).SHARED,
                    reason="numba < 0.68 keeps a compiled copy per checkout path")
def test_two_checkouts_of_the_same_sources_share_one_compiled_copy(tmp_path):
    """Issue 27: a kernel compiled from one checkout is loaded, not compiled, from another checkout of the same
    sources at another path (before: numba filed it under a hash of its folder's path, so every worktree and
    clone compiled its own copy: a Slurm job of a second checkout spent minutes compiling)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import fpirhc

    src = Path(fpirhc.__file__).parent
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "FPIRHC_NUMBA")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    seen = []
    for name in ("checkout-a", "checkout-b"):
        shutil.copytree(src, tmp_path / name / "fpirhc", ignore=shutil.ignore_patterns("__pycache__"))
        p = subprocess.run([sys.executable, "-c", _CALL_KERNEL, str(tmp_path / name)], capture_output=True, text=True,
                           env=env, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        where, cache, hits, misses = p.stdout.split()
        assert where.startswith(str(tmp_path / name)) and cache.startswith(str(tmp_path / "cache")), p.stdout
        seen.append((cache, int(hits), int(misses)))
    (cache_a, hits_a, misses_a), (cache_b, hits_b, misses_b) = seen
    assert cache_a == cache_b and (hits_a, misses_a) == (0, 1), seen  # one version folder; a compiles
    assert (hits_b, misses_b) == (1, 0), seen  # b loads a's copy
    assert [p.name for p in Path(cache_a).iterdir() if p.is_dir()] == ["method"]


@pytest.mark.parametrize("record, every", [("full", 1), ("full", 10), ("horizons", 1), ("summary", 1)])
def test_the_stored_bytes_estimate_bounds_what_a_run_stores(tmp_path, record, every):
    """The disk check's estimate (runs.validate.stored_bytes) is an upper estimate of the bytes a run writes at
    each level, and not a wild one (within 4x), measured on a real fig9 run."""
    from fpirhc.runs.validate import stored_bytes

    cfgs = [scenario_config("fig9", T=0.5, **{"cost.M": m}) for m in (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)]
    out = execute_chunk([JobSpec(i, [], c, st.run_id(c), str(tmp_path), record=record, record_every=every)
                         for i, c in enumerate(cfgs)])  # one batch of 8 runs, as a sweep's chunk writes
    assert {o["status"] for o in out} == {"ok"}
    ix.compact(tmp_path)  # the index copy of the rows counts too
    actual = sum(p.stat().st_size for p in tmp_path.rglob("*.parquet"))
    est = sum(stored_bytes(c, record, every) for c in cfgs)
    assert actual <= est <= 4 * actual, (actual, est)


def test_a_sweep_too_big_for_the_disk_is_refused_before_anything_runs_but_a_cached_rerun_is_not(tmp_path, monkeypatch,
                                                                                              capsys):
    import collections
    import shutil

    from fpirhc.runs.sweep import main

    monkeypatch.chdir(tmp_path)
    args = ["scenario=fig9", "T=0.05", "optimizer.iterations=1", "cost.M=1,2", f"store={tmp_path / 's'}",
            "hydra/launcher=serial"]
    assert main(args) == 0 and "ok 2 / cached 0" in capsys.readouterr().out
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(2 ** 30, 2 ** 30 - 2 ** 16, 2 ** 16))  # 64 KiB free
    assert main(args) == 0 and "ok 0 / cached 2" in capsys.readouterr().out  # nothing new to store: not refused
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main([*args[:3], "cost.M=3,4,5", *args[4:]]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the 3 run(s) not yet stored would take ~" in err[0] and "64 KiB free" in err[0], err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing made, nothing run


def test_a_run_simulates_T_whole_its_last_horizon_cut_to_fit():
    """Issue 27: a run simulates round(T / dt) plant steps; the last horizon is planned whole and applied only
    for what is left of T (before: T was cut down to whole horizons, so T=0.31 and T=0.32 at horizon=20 both
    stopped at 306 steps under two run ids). The cut run is the whole-horizon run's prefix, bit for bit: the
    loop is causal, so the steps before T cannot depend on whether the last horizon runs to its end."""
    from fpirhc.runs.simulate import simulate_config

    for T, N, every in ((0.05, 20, 0), (0.05, 6, 0), (0.047, 10, 3)):
        cfg = scenario_config("fig9", T=T, horizon=N, replan_every=every, **{"optimizer.iterations": 1})
        res = simulate_config(cfg)
        assert res.summary["n_steps"] == round(T / 1e-3), (T, N, every)
        span = every or N - 2
        assert len(res.horizons) == -(-round(T / 1e-3) // span), (T, N, every)  # the cut horizon is recorded
    whole = simulate_config(scenario_config("fig9", T=0.324, horizon=20))  # 18 horizons of 18 steps
    cut = simulate_config(scenario_config("fig9", T=0.31, horizon=20))
    other = simulate_config(scenario_config("fig9", T=0.32, horizon=20))
    assert (len(whole.steps), len(cut.steps), len(other.steps)) == (324, 310, 320)
    num = [c for c in whole.steps.columns if whole.steps[c].dtype.kind == "f"]
    assert len(num) > 5
    np.testing.assert_array_equal(cut.steps[num].to_numpy(), whole.steps[num].to_numpy()[:310])
    assert cut.summary["rms_error"] != other.summary["rms_error"]


def test_a_T_that_is_not_whole_plant_steps_is_refused_in_one_line():
    """One run id per distinct simulation: T = 0.3105 and 0.3104 would both simulate 310 steps of dt = 1 ms."""
    from fpirhc.runs.config import ConfigError

    with pytest.raises(ConfigError) as e:
        scenario_config("fig9", T=0.3105)
    msg = str(e.value)
    assert "\n" not in msg and "T=0.3105 is not a whole number of plant steps of dt=0.001" in msg, msg
    assert scenario_config("fig9", T=0.3).T == 0.3  # 299.99999999999994 steps in floating point: whole



"""What a sweep's driver holds per job (issue 22: the driver of 100,000 jobs under 1 GB): the end-of-sweep compaction
holds one table per group of runs files, not one per file; the rows its catalog absorbs while the workers commit
are kept packed until asked for; the sorted specs of a small sweep are let go as they are handed out."""
from __future__ import annotations

import gc
import json
import math
import tracemalloc
import weakref

import pyarrow.parquet as pq

from fpirhc.bench.store_bench import build_store
from fpirhc.runs import catalog as cat
from fpirhc.runs import index as ix
from fpirhc.runs import store as st
from fpirhc.runs.tables import combine
from store_checks import base, fresh, reference_rows  # noqa: F401 - fixtures and the reference (tests/ helper)


def same(a: dict, b: dict) -> bool:
    """Equal rows, a NaN equal to a NaN."""
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


def test_a_compaction_holds_a_table_per_group_of_files_and_writes_the_rows_of_every_file(tmp_path, base):
    """Before: a table per runs file (a 100,000-job sweep: 1,278 tables of 157 columns, ~1.5 KB of Arrow
    metadata per column each: the driver's compaction peaked at 795 MB); now MERGE_FILES files make one table.
    The combined table is the same; a file wholly recomputed later is removed and its rows left out."""
    n_files = 3 * ix.MERGE_FILES + 5
    build_store(tmp_path, 2 * n_files, result=base, batch=2, steps_rows=20, threads=1)
    build_store(tmp_path, 2, result=base, batch=2, steps_rows=20, threads=1)  # runs 0, 1 again: a newer batch
    stems = set(ix.scan_runs(tmp_path))
    one_each = ix._read_fresh(tmp_path, stems)
    grouped = ix._read_fresh(tmp_path, stems, merge=True)
    assert len(one_each) == n_files + 1
    assert len(grouped) <= math.ceil((n_files + 1) / ix.MERGE_FILES)
    assert ix._n_files(grouped) == n_files + 1
    assert combine(grouped)[0].equals(combine(one_each)[0])
    r = ix.compact(tmp_path)
    assert (r["rows"], r["read"], r["removed"], r["left_out"]) == (2 * n_files, n_files, 1, 0)
    want = reference_rows(tmp_path)
    seg = pq.read_table(next((tmp_path / "index").glob("seg-*.parquet"))).to_pylist()
    assert len(seg) == len(want) == 2 * n_files
    for row in seg:
        assert same({k: v for k, v in row.items() if not k.startswith("_file")},
                    {k: v for k, v in want[row["run_id"]].items() if k != "_file"})
        assert row["_file"] == want[row["run_id"]]["_file"]


def test_the_rows_a_catalog_absorbs_are_kept_packed_and_made_the_same_when_asked(tmp_path, base, fresh):
    """A sweep's driver refreshes its catalog while the workers commit, absorbing every run of the sweep. Before:
    a dict of the key columns per run (1,329 bytes a run of this store); now a tuple until the row is asked for,
    the values a batch's runs share (its file, sizes, checksums, code, status) one object each (449 bytes)."""
    build_store(tmp_path, 4, result=base, batch=4, steps_rows=20, threads=1)
    catalog = st.Store(tmp_path).catalog()
    n = 600
    build_store(tmp_path, 4 + n, start=4, result=base, batch=100, steps_rows=20, threads=1)
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        catalog.refresh()
        gc.collect()
        per_row = (tracemalloc.get_traced_memory()[0] - before) / n
    finally:
        tracemalloc.stop()
    assert len(catalog.rows) == 4 + n
    assert per_row < 600, f"{per_row:.0f} bytes held per absorbed row"  # as dicts: 1,329; packed: 449
    want = reference_rows(tmp_path)
    for rid in want:
        row = catalog.rows[rid]
        assert row is catalog.rows[rid]  # made once
        assert same(row, {c: want[rid].get(c) for c in cat.KEY_COLUMNS})
    # an older commit of a run absorbed after a newer one is ignored, as before
    rid = sorted(want)[-1]
    newer = catalog.rows[rid]
    catalog.rows.put_values(tuple({**newer, "_file": "0"}.get(c) for c in cat.KEY_COLUMNS))
    assert catalog.rows[rid] is newer


def test_the_sorted_specs_are_let_go_as_they_are_handed_out(tmp_path, monkeypatch):
    """A sweep of at most SORT_LIMIT jobs lists and sorts its specs (each with its config) before running any;
    the list used to hold every spec to the end of the sweep."""
    from fpirhc.runs import launcher as L
    from fpirhc.runs import pool
    from fpirhc.runs.jobs import JobSpec
    from fpirhc.runs.scenarios import scenario_config

    cfg = scenario_config("fig9", T=0.02, **{"optimizer.iterations": 1})
    n, refs, alive = 30, [], []

    def dispatch(jobs, *a, **k):
        for i, s in enumerate(jobs):
            if i % 10 == 9:  # a full collection is ~0.1-0.3 s in a test process: at three points, not 30
                gc.collect()
                alive.append(sum(r() is not None for r in refs))  # of the specs handed out before s
            refs.append(weakref.ref(s))
            yield [s], [{"num": s.num, "status": "ok", "run_id": s.run_id}]

    monkeypatch.setattr(pool, "dispatch", dispatch)
    specs = (JobSpec(i, [f"cost.M={i}"], cfg, f"rid{i}", str(tmp_path / "s")) for i in range(n))
    out = L.run_specs(specs, n_jobs=2, backend="fork", progress=False, total=n)
    assert sorted(out) == list(range(n)) and len(alive) == n // 10
    assert max(alive) <= 1, alive  # the last chunk's, at most; before: every spec handed out so far (9, 19, 29)

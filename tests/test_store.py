"""fpirhc.store: run ids, atomic writes, commit marker, locks, readers and filters (fast, in-process)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import fpirhc
from fpirhc.runs import store as st
from fpirhc.runs.config import apply_overrides, flatten
from fpirhc.runs.scenarios import SCENARIOS, scenario_config

CONTRACT_RUN_COLUMNS = ["run_id", "status", "error", "traceback", "started", "finished", "pid", "host", "version",
                        "git_commit"]


@pytest.fixture(scope="module")
def results():
    """Two short real runs: fig9 (with horizons/eigenvalues) and free motion (no horizons)."""
    a = fpirhc.simulate("fig9", T=0.03, **{"optimizer.iterations": 1})
    b = fpirhc.simulate("free_coupled", T=0.03)
    return a, b


def _write(store, result, status=None, **kw):
    rid = st.run_id(result.config)
    with store.lock(rid):
        store.write(rid, st.result_row(result.config, result, status=status or result.status.value, **kw),
                    result.steps, result.horizons)
    return rid


def test_run_id_is_a_hash_of_the_resolved_config_only():
    a = scenario_config("fig9", horizon=10, **{"optimizer.iterations": 5})
    b = scenario_config("fig9", **{"optimizer.iterations": 5.0}, horizon=10)  # other order, other spelling
    assert st.run_id(a) == st.run_id(b)
    assert st.run_id(a) == st.run_id(flatten(a))
    assert len(st.run_id(a)) == 16 and int(st.run_id(a), 16) >= 0
    assert st.run_id(a) != st.run_id(apply_overrides(a, {"cost.alpha_c": 6}))
    assert st.run_id(SCENARIOS["fig9"]) == st.run_id(scenario_config("fig9", horizon=6))  # default horizon
    # independent reference: sha256 of the sorted JSON of the flat config, without the keys added later that
    # hold the value of the earlier behaviour (LATER_KEYS)
    import hashlib

    from fpirhc.runs.config import LATER_KEYS
    flat = {k: v for k, v in flatten(a).items() if not (k in LATER_KEYS and v == LATER_KEYS[k])}
    assert set(flatten(a)) - set(flat) == set(LATER_KEYS)
    ref = hashlib.sha256(json.dumps(flat, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]
    assert st.run_id(a) == ref
    # stable across processes (no hash randomisation, no time or path)
    code = "import fpirhc.runs.store as s, fpirhc.runs.scenarios as c; print(s.run_id(c.scenario_config('fig9', horizon=10, **{'optimizer.iterations': 5})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONHASHSEED": "123"})
    assert out.stdout.strip() == st.run_id(a)


def test_resolve_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(st.STORE_ENV, raising=False)
    assert st.resolve_store() == tmp_path / "results"
    monkeypatch.setenv(st.STORE_ENV, str(tmp_path / "env_store"))
    assert st.resolve_store() == tmp_path / "env_store"
    assert st.resolve_store("rel") == tmp_path / "rel"
    assert not (tmp_path / "results").exists() and not (tmp_path / "env_store").exists()


def test_round_trip_of_the_three_datasets(tmp_path, results):
    a, b = results
    store = st.Store(tmp_path / "s")
    ra, rb = _write(store, a, overrides=["T=0.03"]), _write(store, b)
    files = sorted(p.name for p in (tmp_path / "s" / "runs").iterdir())
    assert len(files) == 2 and all(f.startswith("b") and "-" in f for f in files)  # a batch each
    assert {st.Store(tmp_path / "s").data_file("steps", r).name for r in (ra, rb)} == set(files)
    runs = store.runs()
    assert len(runs) == 2 and set(runs.run_id) == {ra, rb}
    for c in CONTRACT_RUN_COLUMNS + list(flatten(a.config)):
        assert c in runs.columns, c
    summary_keys = [k for k in a.summary if k not in ("status", "message")]
    for k in summary_keys:
        assert k in runs.columns, k
    row = runs.set_index("run_id").loc[ra]
    assert row["status"] == "ok" and row["scenario"] == "fig9" and row["optimizer.iterations"] == 1
    assert row["rms_error"] == pytest.approx(a.summary["rms_error"])
    assert row["plant.m"] == (1.0, 2.0)
    assert row["pid"] == os.getpid() and row["version"] == fpirhc.__version__
    assert row["overrides"] == "T=0.03"
    assert isinstance(row["started"], pd.Timestamp) and row["finished"] >= row["started"]

    steps = store.steps(run_ids=[ra])
    assert list(steps.columns) == ["run_id"] + list(a.steps.columns)
    pd.testing.assert_frame_equal(steps.drop(columns="run_id"), a.steps, check_dtype=False)
    hz = store.horizons(run_ids=ra)
    assert len(hz) == len(a.horizons) > 0
    for col in ("F_opt", "lambda_opt", "eigenvalues"):
        assert pq.read_schema(store.data_file("horizons", ra)).field(col).type == pa.list_(pa.float64())
        for got, want in zip(hz[col], a.horizons[col]):
            assert isinstance(got, np.ndarray)
            np.testing.assert_array_equal(got, want)
    assert store.horizons(run_ids=[rb]).shape[0] == 0        # free motion: an empty table, still a file
    assert store.is_complete(ra) and store.is_complete(rb)
    assert len(store.steps()) == len(a.steps) + len(b.steps)


def test_filters(tmp_path, results):
    a, b = results
    store = st.Store(tmp_path)
    ra, rb = _write(store, a), _write(store, b)
    assert store.runs(scenario="fig9").run_id.tolist() == [ra]
    assert set(store.runs(scenario=["fig9", "free_coupled"]).run_id) == {ra, rb}
    assert store.runs(where={"optimizer.iterations": 1, "controller": "rhc"}).run_id.tolist() == [ra]
    assert store.runs(where={"plant.model_error": False}).run_id.tolist() == [rb]
    assert store.runs(where={"plant.m": (1.0, 2.0)}).shape[0] == 2
    assert len(store.steps(scenario="free_coupled")) == len(b.steps)
    assert set(store.horizons(where={"controller": "rhc"}).run_id) == {ra}
    assert len(st.read_runs(tmp_path, status="ok")) == 2
    with pytest.raises(KeyError, match="scenaro.*did you mean 'scenario'"):
        store.runs(scenaro="fig9")


def test_empty_or_missing_store_reads_empty(tmp_path):
    store = st.Store(tmp_path / "nothing")
    assert store.runs().empty and "run_id" in store.runs().columns
    assert store.steps().empty and store.horizons().empty
    assert not (tmp_path / "nothing").exists()


def test_unreadable_and_temp_files_are_skipped(tmp_path, results):
    a, _ = results
    store = st.Store(tmp_path)
    ra = _write(store, a)
    (tmp_path / "runs" / "broken.parquet").write_bytes(b"PAR1 not really")
    (tmp_path / "runs" / f".{ra}.parquet.999.tmp").write_bytes(b"half")
    with pytest.warns(UserWarning, match="broken.parquet"):
        runs = store.runs()
    assert runs.run_id.tolist() == [ra]


def test_runs_row_is_the_commit_marker(tmp_path, results):
    a, _ = results
    store = st.Store(tmp_path)
    ra = _write(store, a)
    steps = store.data_file("steps", ra)
    (tmp_path / "runs" / steps.name).unlink()  # a batch whose runs file was never written (killed before it)
    assert store.runs().empty and store.steps().empty and not store.is_complete(ra)
    assert steps.exists()
    from fpirhc.store import orphans
    assert orphans(tmp_path) == sorted([steps, tmp_path / "horizons" / steps.name])  # verify reports them


def test_many_runs_in_one_batch_and_a_recompute_replaces_atomically(tmp_path, results):
    """A batch commits several runs at once; a run committed again is its newest row, and its old files stay
    readable until the new batch is committed (then compaction removes what no run needs any more)."""
    a, b = results
    store = st.Store(tmp_path)
    ra, rb = st.run_id(a.config), st.run_id(b.config)
    items = [st.BatchItem(r, st.result_row(x.config, x, status="ok"), x.step_columns, x.horizon_columns)
             for r, x in ((ra, a), (rb, b))]
    name = store.write_batch(items)
    assert [p.stem for p in store.files("runs")] == [name] and store.is_complete(ra) and store.is_complete(rb)
    pd.testing.assert_frame_equal(store.steps(run_ids=[rb]).drop(columns="run_id"), b.steps, check_dtype=False)
    pd.testing.assert_frame_equal(store.steps(run_ids=[ra]).drop(columns="run_id"), a.steps, check_dtype=False)
    # recompute a only: its new row wins, b still reads from the first batch, nothing is deleted yet
    row = {**st.result_row(a.config, a, status="ok"), "rms_error": 123.0}
    second = store.write(ra, row, a.steps, a.horizons)
    runs = store.runs().set_index("run_id")
    assert runs.loc[ra, "rms_error"] == 123.0 and runs.loc[ra, "batch"] == second and runs.loc[rb, "batch"] == name
    assert len(store.steps(run_ids=[ra])) == len(a.steps)  # one copy, from the newest batch
    from fpirhc.runs.index import compact
    compact(tmp_path)
    assert {p.stem for p in store.files("runs")} == {name, second}  # the first batch still holds b
    store.write(rb, st.result_row(b.config, b, status="ok"), b.steps, b.horizons)
    assert compact(tmp_path)["removed"] == 1 and name not in {p.stem for p in store.files("runs")}
    assert not (tmp_path / "steps" / f"{name}.parquet").exists() and len(st.read_runs(tmp_path)) == 2


def test_write_is_atomic_under_kill(tmp_path, results):
    """A writer killed mid-file leaves only a hidden temp file without a footer; a rewrite cleans it."""
    a, _ = results
    rid = st.run_id(a.config)
    code = f"""
import fpirhc, fpirhc.runs.store as st
r = fpirhc.simulate("fig9", T=0.03, **{{"optimizer.iterations": 1}})
s = st.Store({str(tmp_path)!r})
with s.lock({rid!r}):
    s.write({rid!r}, st.result_row(r.config, r, status="ok"), r.steps, r.horizons)
"""
    p = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, st.WRITE_DELAY_ENV: "30"})
    try:
        import time
        deadline = time.time() + 60
        while time.time() < deadline:
            tmps = list((tmp_path / "steps").glob(".*.tmp")) if (tmp_path / "steps").exists() else []
            if tmps and tmps[0].stat().st_size > 0:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the writer never started writing")
        p.kill()
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert store_listing(tmp_path)["steps"] == []           # no final-named steps file
    with pytest.raises(Exception):
        pq.read_table(tmps[0])                              # the partial file is not readable
    store = st.Store(tmp_path)
    assert store.runs().empty and not store.is_complete(rid)
    _write(store, a)                                        # the stale lock (dead pid) is taken over
    assert store.is_complete(rid)
    from fpirhc.runs.index import compact
    compact(tmp_path)                                       # removes the temp files of dead writers
    assert not list(tmp_path.rglob("*.tmp")) and not list((tmp_path / "locks").iterdir())


def store_listing(path):
    return {ds: sorted(p.name for p in (path / ds).glob("*.parquet")) if (path / ds).exists() else []
            for ds in st.DATASETS}


def test_lock_excludes_a_second_writer_and_takes_over_stale_locks(tmp_path):
    store = st.Store(tmp_path)
    with store.lock("abc"):
        with pytest.raises(st.LockHeld, match="being computed by pid"):
            with store.lock("abc"):
                pass
    assert not (tmp_path / "locks" / "abc.lock").exists()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    import socket
    (tmp_path / "locks" / "abc.lock").write_text(json.dumps({"pid": int(dead.stdout), "host": socket.gethostname()}))
    with store.lock("abc"):
        assert json.loads((tmp_path / "locks" / "abc.lock").read_text())["pid"] == os.getpid()
    (tmp_path / "locks" / "abc.lock").write_text(json.dumps({"pid": 1, "host": "another-host"}))
    with pytest.raises(st.LockHeld):
        with store.lock("abc"):
            pass
    with store.lock("abc", force=True):
        pass


def test_failed_row_and_is_complete(tmp_path, results):
    a, _ = results
    store = st.Store(tmp_path)
    rid = st.run_id(a.config)
    with store.lock(rid):
        store.write(rid, st.result_row(a.config, None, status="failed", error="RuntimeError: x",
                                       traceback="Traceback ...\nRuntimeError: x"))
    runs = store.runs()
    assert runs.status.tolist() == ["failed"] and runs.traceback.iloc[0].endswith("RuntimeError: x")
    assert "rms_error" not in runs.columns
    assert not store.is_complete(rid)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a failed run has no tables: no warning either
        assert store.steps().empty and store.horizons(status="failed").empty


def test_result_from_other_simulation_code_is_not_complete(tmp_path):
    import fpirhc
    from fpirhc.runs.store import Store, code_fingerprint, result_row, run_id

    cfg = fpirhc.scenario_config("fig9", T=0.01)
    res = fpirhc.simulate_config(cfg)
    st = Store(tmp_path)
    rid = run_id(cfg)
    row = result_row(cfg, res, status="ok")
    assert row["code"] == code_fingerprint() and len(row["code"]) == 16
    st.write(rid, row, res.steps, res.horizons)
    assert st.is_complete(rid) and st.is_complete(rid, code_fingerprint())
    st.write(rid, {**row, "code": "0" * 16}, res.steps, res.horizons)
    assert st.is_complete(rid) and not st.is_complete(rid, code_fingerprint())


def test_checksums_in_the_runs_row_and_rows_written_before_them(tmp_path, results):
    """Each runs row carries sha256+size of its data files; a first-layout row without them (written by an
    older fpirhc) is checked by decoding its files."""
    import hashlib

    from v1_store import write_v1

    a, _ = results
    store = st.Store(tmp_path)
    rid = _write(store, a)
    row = store.run_row(rid)
    for ds in ("steps", "horizons"):
        data = store.data_file(ds, rid).read_bytes()
        assert row[f"{ds}_sha256"] == hashlib.sha256(data).hexdigest() and row[f"{ds}_bytes"] == len(data)
    assert store.check(rid) == (True, "")
    old = st.Store(tmp_path / "v1")
    legacy = {k: v for k, v in row.items() if not k.endswith(("_sha256", "_bytes", "_check")) and k != "batch"}
    write_v1(old.path, rid, legacy, a.steps, a.horizons, checksums=False)
    assert old.check(rid) == (True, "") and old.data_file("steps", rid) == old.file("steps", rid)
    f = old.file("steps", rid)
    data = bytearray(f.read_bytes())
    data[len(data) // 2 - 2048: len(data) // 2 + 2048] = bytes(4096)
    f.write_bytes(data)
    ok, why = old.check(rid)
    assert not ok and why.startswith("steps file unreadable ("), why
    f.unlink()
    assert old.check(rid) == (False, "steps file missing")


def test_a_verified_run_is_not_hashed_again_but_a_damaged_one_is_caught(tmp_path, results, monkeypatch):
    from fpirhc.runs import hashing

    store = st.Store(tmp_path)
    rid = _write(store, results[0])
    code = st.code_fingerprint()
    assert store.check(rid, code) == (True, "")
    hashed = []
    real = hashing._digest

    def counting(path):
        hashed.append(1)
        return real(path)

    monkeypatch.setattr(hashing, "_digest", counting)
    assert store.check(rid, code) == (True, "") and hashed == []  # unchanged files: the earlier verification holds
    p = store.data_file("steps", rid)
    data = bytearray(p.read_bytes())
    data[200:1200] = bytes(1000)  # same size; the write changes the modification time
    p.write_bytes(bytes(data))
    ok, why = store.check(rid, code)
    assert not ok and "steps file damaged" in why and hashed


def test_a_store_of_the_first_layout_reads_as_before(tmp_path, results):
    """Runs written one file per run (the first layout) read, filter, verify and are cached as before, and the
    same run ids land beside them in batches."""
    from v1_store import write_v1

    a, b = results
    ra, rb = st.run_id(a.config), st.run_id(b.config)
    write_v1(tmp_path, ra, st.result_row(a.config, a, status="ok"), a.steps, a.horizons)
    store = st.Store(tmp_path)
    assert store.runs().run_id.tolist() == [ra] and store.is_complete(ra, st.code_fingerprint())
    pd.testing.assert_frame_equal(store.steps(run_ids=ra).drop(columns="run_id"), a.steps, check_dtype=False)
    _write(store, b)
    assert set(store.runs().run_id) == {ra, rb} and len(store.steps()) == len(a.steps) + len(b.steps)
    from fpirhc.runs.index import compact
    compact(tmp_path)
    assert set(st.read_runs(tmp_path).run_id) == {ra, rb} and (tmp_path / "runs" / f"{ra}.parquet").exists()


def test_git_commit_is_the_checkouts_head(monkeypatch):
    """Run from a git checkout, a run's provenance names the checkout's commit. It was always None: the
    checkout was looked for one folder too low (in the package, not the repository)."""
    from pathlib import Path

    from fpirhc.runs import provenance

    root = Path(provenance.__file__).resolve().parents[2]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    if not (root / ".git").exists() or head.returncode != 0:
        pytest.skip("not run from a git checkout")
    monkeypatch.delenv("FPIRHC_GIT_COMMIT", raising=False)
    monkeypatch.setattr(provenance, "_GIT", {})
    assert provenance.git_commit() in (head.stdout.strip(), head.stdout.strip() + "-dirty")


def test_the_catalog_reads_the_key_columns_and_the_whole_table_only_for_a_row(tmp_path, results, monkeypatch):
    """A job not in a 100,000-run store costs the run ids and key columns (a few hundredths of a second), not the
    ~150 columns of every row (a few tenths): the whole table is read when a row must be made (it is checked
    against its checksum, which covers all columns), once. (A value changed behind its checksum, through the
    sweep and its segments: tests/test_faults_28.py.)"""
    from fpirhc.runs import catalog, index

    store = st.Store(tmp_path)
    rid = _write(store, results[0])
    other = _write(store, results[1])
    index.compact(tmp_path)
    reads = []
    real = index.read_runs_table

    def counting(*a, **kw):
        reads.append(kw.get("columns"))
        return real(*a, **kw)

    monkeypatch.setattr(catalog, "read_runs_table", counting)
    cat = catalog.Catalog(tmp_path).refresh()
    assert len(cat.rows) == 2 and "0" * 16 not in cat.rows and rid in cat.rows
    assert cat.rows.get("0" * 16) is None and reads == [catalog.KEY_COLUMNS]  # the key columns only
    first = cat.rows._table.column("_file").to_pylist()[cat.rows._pos[rid]]
    _write(store, results[0])  # a recompute of rid committed since (another sweep's batch): absorbed cheaply
    cat.refresh()
    assert reads == [catalog.KEY_COLUMNS] and cat.rows._whole is not None
    row = cat.rows[rid]
    assert row["_file"] != first and catalog.commit_key(row["_file"]) > catalog.commit_key(first)  # the newer
    assert reads == [catalog.KEY_COLUMNS] and row["status"] == "ok"  # the absorbed batch's row, made from it
    assert cat.rows[other]["run_id"] == other and reads == [catalog.KEY_COLUMNS, None]  # a row of the key table
    assert "rms_error" in cat.rows._table.column_names and "_row_damage" not in cat.rows[other]
    again = cat.rows[rid]  # now from the whole table (the absorbed rows are in it): still the newer commit
    assert again["_file"] == row["_file"] and "_row_damage" not in again and len(reads) == 2  # read once

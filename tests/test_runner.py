"""The runner at study size (issue 22): jobs composed lazily and fast, batched commits, recording levels, a killed
or damaged batch, and a 100,000-job sweep's driver."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import fpirhc
from fpirhc.runs import store as st
from fpirhc.runs.jobs import JobSpec, execute_chunk
from fpirhc.runs.prepare import plan
from fpirhc.runs.scenarios import scenario_config

ENV = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
ENV.pop(st.STORE_ENV, None)


@pytest.mark.parametrize("args", [
    ["sweep=readings"], ["sweep=readings_constraint"], ["sweep=paper", "T=0.5"], ["sweep=horizon_leverage"],
    ["scenario=fig5,fig9", "plant=decoupled,preset", "+horizon=6,8", "q0_offset=[0.01,0],[0,0]", "cost=untamed",
     "horizon_dt=0.001,0.002", "replan_every=0,2,4", "T=0.3"],
])
def test_the_fast_run_id_is_the_run_id_of_the_built_config(args):
    """A cached job's id comes from the preset's flat config and the job's typed values, without building the
    config (flat_overrides): it must be exactly the id of the config built and validated the slow way."""
    sp = plan(args, full_check=0)
    combos = list(sp.combos())
    random.Random(0).shuffle(combos)
    n = 0
    for combo in combos[:150]:
        try:
            full = sp.composer(0, combo)
        except Exception:  # noqa: BLE001 - an invalid combination has no id to compare
            continue
        light = sp.composer.light(0, combo, lambda spec: True)
        assert light is not None and light.config is None and light.run_id == full.run_id, combo
        n += 1
    assert n >= min(20, len(combos) // 2)


def test_run_ids_from_a_base_are_run_id_for_every_kind_of_change():
    """RunIds reuses the base's JSON text for the values a config shares with it: the id must be run_id's for
    changed scalars, lists, numpy scalars, a key of LATER_KEYS at its earlier-behaviour value and off it, and
    a config with other keys (the plain path)."""
    from fpirhc.runs import config as C
    from fpirhc.runs.provenance import RunIds, run_id
    from fpirhc.runs.scenarios import SCENARIOS

    base = C.flatten(SCENARIOS["fig9"])
    ids = RunIds(base)
    later = next(k for k in C.LATER_KEYS if k in base)
    lists = [k for k, v in base.items() if isinstance(v, (list, tuple))]
    assert lists, "fig9 has list-valued keys"
    cases = [{}, {"cost.M": 2.5}, {"cost.M": np.float64(2.5)}, {"T": 1}, {lists[0]: [0.5, 1e-300]},
             {later: C.LATER_KEYS[later]}, {"T": float("nan")}, {"scenario": "fig9 \u00e9"},
             {"cost.M": {"b": 1, "a": [2, {"d": 3, "c": None}]}}]  # a nested value: its keys sorted as run_id sorts
    if not isinstance(C.LATER_KEYS[later], bool):
        cases.append({later: None})
    seen = set()
    for change in cases:
        flat = {**base, **change}
        assert ids(flat) == run_id(flat), change
        seen.add(ids(flat))
    assert len(seen) >= len(cases) - 2  # the changes give other ids (the LATER_KEYS default and {} may coincide)
    other = {**base, "extra.key": 1}
    assert ids(other) == run_id(other)


def test_a_file_hashed_ahead_gives_the_digest_of_the_file_as_it_is_when_asked(tmp_path):
    import hashlib

    from fpirhc.runs import hashing

    paths = []
    for i in range(4):
        p = tmp_path / f"f{i}.bin"
        p.write_bytes(os.urandom(300_000 + i))
        paths.append(str(p))
    hashing.ahead(paths)
    for p in paths[:2]:
        assert hashing.sha(p) == hashlib.sha256(Path(p).read_bytes()).hexdigest()
    Path(paths[2]).write_bytes(b"changed after it was hashed ahead")  # size, mtime change
    assert hashing.sha(paths[2]) == hashlib.sha256(b"changed after it was hashed ahead").hexdigest()
    assert hashing.sha(str(tmp_path / "missing")) is None
    assert hashing.sha(paths[3]) == hashlib.sha256(Path(paths[3]).read_bytes()).hexdigest()


def test_a_forked_child_hashes_what_its_parent_was_hashing_ahead(tmp_path):
    """A pool worker forked while the driver hashes ahead must not wait for a digest its thread-less copy of
    the hasher would never compute: it hashes the file itself."""
    import hashlib

    from fpirhc.runs import hashing

    big = tmp_path / "big.bin"
    big.write_bytes(os.urandom(64 << 20))
    want = hashlib.sha256(big.read_bytes()).hexdigest()
    hashing.ahead([str(big)])
    pid = os.fork()
    if pid == 0:  # the child: one answer, then out (never back into pytest)
        code = 0 if hashing.sha(str(big)) == want else 1
        os._exit(code)
    deadline = time.time() + 60
    while time.time() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child waited for its parent's hash thread")
    assert os.waitstatus_to_exitcode(status) == 0
    assert hashing.sha(str(big)) == want


def test_composer_equals_hydras_full_composition_on_a_large_grid():
    sp = plan(["scenario=fig5,fig9", "cost.M=range(1,40)", "optimizer.iterations=1,21", "T=0.2"], full_check=0)
    full = plan(["scenario=fig5,fig9", "cost.M=range(1,40)", "optimizer.iterations=1,21", "T=0.2"], full_check=0,
                fast=False)
    assert sp.count == 2 * 39 * 2 and sp.jobs is None  # too many to compose up front: checked pairwise
    combos = list(sp.combos())
    for num in (0, 1, 77, 155):
        a, b = sp.composer(num, combos[num]), full.composer(num, combos[num])
        assert a.config == b.config and a.run_id == b.run_id


def test_pairwise_check_catches_a_bad_combination_of_two_axes():
    """A large sweep is not composed job by job before it starts, but every pair of values of two axes is:
    tracking.target=optimized with horizon_dt = 2 dt is refused up front, in one line."""
    from fpirhc.runs.prepare import SweepError

    with pytest.raises(SweepError, match="tracking.target=optimized needs horizon_dt = dt"):
        plan(["cost.M=range(1,2000)", "tracking.target=estimated,optimized", "horizon_dt=0,0.002"], full_check=10)


@pytest.fixture(scope="module")
def short():
    return scenario_config("fig9", T=0.2, **{"optimizer.iterations": 1})


def _spec(cfg, store, num=0, **kw):
    return JobSpec(num, [f"#{num}"], cfg, st.run_id(cfg), str(store), **kw)


def test_recording_levels_keep_the_same_summary(tmp_path, short):
    """record=full|horizons|summary and record_every=K store less, never other numbers: the summary metrics are
    computed from the whole run before anything is dropped."""
    out = {}
    for level, every in (("full", 1), ("full", 10), ("horizons", 1), ("summary", 1)):
        s = tmp_path / f"{level}{every}"
        o = execute_chunk([_spec(short, s, record=level, record_every=every)])[0]
        assert o["status"] == "ok"
        out[(level, every)] = (st.read_runs(s), st.read_steps(s), st.read_horizons(s),
                               sum(p.stat().st_size for p in s.rglob("*.parquet")))
    ref_runs, ref_steps, ref_hz, ref_bytes = out[("full", 1)]
    metrics = [c for c in ref_runs.columns if c.startswith(("rms_", "max_", "min_", "delay_", "grad_", "eig_"))]
    assert len(metrics) > 20
    for key, (runs, steps, hz, size) in out.items():
        pd.testing.assert_frame_equal(runs[metrics], ref_runs[metrics])
        assert runs.record.iloc[0] == key[0] and runs.record_every.iloc[0] == key[1]
    assert len(out[("full", 10)][1]) == (len(ref_steps) + 9) // 10
    np.testing.assert_array_equal(out[("full", 10)][1]["q1"].to_numpy(), ref_steps["q1"].to_numpy()[::10])
    assert out[("horizons", 1)][1].empty and len(out[("horizons", 1)][2]) == len(ref_hz)
    assert out[("summary", 1)][1].empty and out[("summary", 1)][2].empty
    sizes = [out[k][3] for k in (("full", 1), ("full", 10), ("horizons", 1), ("summary", 1))]
    assert sizes == sorted(sizes, reverse=True) and len(set(sizes)) == 4
    assert not list((tmp_path / "summary1").glob("steps/*")) and not list((tmp_path / "summary1").glob("horizons/*"))


def test_a_stored_level_serves_a_lower_request_not_a_higher_one(tmp_path, short):
    s = tmp_path / "s"
    assert execute_chunk([_spec(short, s, record="horizons")])[0]["status"] == "ok"
    assert execute_chunk([_spec(short, s, record="summary")])[0]["status"] == "cached"
    assert execute_chunk([_spec(short, s, record="horizons")])[0]["status"] == "cached"
    assert execute_chunk([_spec(short, s, record="full")])[0]["status"] == "ok"   # steps asked: recomputed
    assert execute_chunk([_spec(short, s, record="full", record_every=5)])[0]["status"] == "cached"
    runs = st.read_runs(s)
    assert len(runs) == 1 and runs.record.iloc[0] == "full"


def test_a_chunk_commits_its_runs_as_one_batch(tmp_path, short):
    cfgs = [scenario_config("fig9", T=0.1, **{"optimizer.iterations": 1, "cost.M": m}) for m in (1, 2, 3)]
    outs = execute_chunk([_spec(c, tmp_path, num=i) for i, c in enumerate(cfgs)])
    assert [o["status"] for o in outs] == ["ok"] * 3
    assert len(list((tmp_path / "runs").glob("*.parquet"))) == 1
    runs = st.read_runs(tmp_path)
    assert runs.batch.nunique() == 1 and len(runs) == 3
    assert all(len(st.read_steps(tmp_path, run_ids=[r])) == 100 for r in runs.run_id)


def test_a_damaged_batch_file_makes_exactly_its_runs_stale(tmp_path, short):
    cfgs = [scenario_config("fig9", T=0.1, **{"optimizer.iterations": 1, "cost.M": m}) for m in (1, 2)]
    execute_chunk([_spec(cfgs[0], tmp_path, num=0)])
    execute_chunk([_spec(cfgs[1], tmp_path, num=1)])
    store = st.Store(tmp_path)
    f = store.data_file("horizons", st.run_id(cfgs[0]))
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x01
    f.write_bytes(bytes(data))
    outs = execute_chunk([_spec(c, tmp_path, num=i) for i, c in enumerate(cfgs)])
    assert [o["status"] for o in outs] == ["ok", "cached"]
    assert st.Store(tmp_path).check(st.run_id(cfgs[0]), st.code_fingerprint()) == (True, "")


@pytest.mark.slow
def test_a_batch_killed_mid_write_loses_only_its_uncommitted_runs(tmp_path):
    """SIGKILL while a chunk's batch is being written: the runs committed by earlier batches stay, the killed
    batch's runs are simply absent (nothing half written is read), and a rerun computes only those."""
    store = tmp_path / "s"
    args = ["T=0.05", "cost.M=1,2,3,4,5,6", "hydra.launcher.n_jobs=1", f"store={store}"]
    first = subprocess.run([sys.executable, "-m", "fpirhc.sweep", "cost.M=1,2", *args[:1], args[2], args[3]],
                           cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=1200)
    assert first.returncode == 0, first.stdout + first.stderr
    p = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *args], cwd=tmp_path, start_new_session=True,
                         env={**ENV, st.WRITE_DELAY_ENV: "60"}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 900  # a hang guard: on a cold kernel cache the sweep compiles first
        while time.time() < deadline and not [t for t in store.glob("steps/.*.tmp") if t.stat().st_size]:
            time.sleep(0.05)
        assert [t for t in store.glob("steps/.*.tmp")], "the batch never started writing"
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    runs = st.read_runs(store)
    assert sorted(runs["cost.M"]) == [1.0, 2.0] and st.read_steps(store).run_id.nunique() == 2
    q = subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=tmp_path, env=ENV, capture_output=True,
                       text=True, timeout=600)
    assert q.returncode == 0 and "ok 4 / cached 2" in q.stdout, q.stdout + q.stderr
    from fpirhc.store import main as store_main
    assert store_main(["verify", "--store", str(store)]) == 0
    assert not list(store.rglob("*.tmp"))


@pytest.mark.slow
def test_a_100000_job_sweep_starts_at_once_and_its_driver_stays_small(tmp_path):
    """The driver of a 100,000-job sweep validates the axes, then streams the jobs: the first jobs finish while
    it has composed only what the workers need, and its memory stays far below 1 GB. (How soon the first job
    starts is a bench figure; the bound here only stops a hang.)"""
    p = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", "T=0.01", "record=summary", "cost.M=range(1,100001)",
                          f"store={tmp_path / 's'}"], cwd=tmp_path, env=ENV, start_new_session=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    done, rss = 0, 0
    try:
        deadline = time.time() + 900  # a hang guard: on a cold kernel cache the driver compiles first
        while time.time() < deadline and done < 200:
            line = p.stdout.readline()
            if not line:
                break
            done += " ok " in line and "] job " in line
            status = Path(f"/proc/{p.pid}/status").read_text()
            rss = max(rss, int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("VmHWM"))))
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    assert done >= 200, "the first jobs of the 100,000-job sweep did not run"
    assert rss / 1024 < 1024, f"driver peak memory {rss / 1024:.0f} MB"


def test_the_modules_left_out_of_the_kernel_cache_hash_hold_no_kernel():
    """Editing result.py or closed_loop.py does not recompile the kernels (the cache folder's hash leaves them
    out): that is only sound while they define no compiled function and no kernel module imports from them."""
    from fpirhc.method import _cache

    here = Path(_cache.__file__).parent
    for name in _cache.NO_KERNELS:
        src = (here / name).read_text()
        for marker in ("@jit", "jit_inline(", "@jit_inline", "cfunc", "c_function(", "plant_function("):
            assert marker not in src, (name, marker)
    stem = {n[:-3] for n in _cache.NO_KERNELS}
    for f in here.glob("*.py"):
        if f.name in _cache.NO_KERNELS or "@jit" not in f.read_text() and "jit_inline" not in f.read_text():
            continue
        for line in f.read_text().splitlines():
            if line.startswith(("from .", "import .")):
                mod = line.split()[1].lstrip(".")
                assert mod not in stem, (f.name, line)


def test_seeded_sweep_values_parse_as_hydra_parses_them():
    """The composer takes an axis' values from the parsed sweep instead of parsing each "key=value" again: each
    must be what Hydra's parser gives for that string."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    sp = plan(["cost.M=range(1,30)", "q0_offset=[0.01,0],[0,0.02]", "optimizer.rule=transpose,shooting",
               "tracking.t_switch=0,0.5,1.5", "T=0.2"], full_check=0)
    parser = OverridesParser.create()
    seeded = dict(sp.composer._parsed)
    assert len(seeded) >= 29 + 2 + 2 + 3
    for line, o in seeded.items():
        want = parser.parse_overrides([line])[0]
        assert (o.key_or_group, o.value(), o.package, o.is_sweep_override()) == \
            (want.key_or_group, want.value(), want.package, want.is_sweep_override()), line


def test_a_long_axis_is_checked_by_type_everywhere_and_in_full_where_ranges_are_decided():
    """An axis of 100,000 values is not checked by building 100,000 configs: every value is typed and checked
    finite, and the values that decide a range are checked in full (a bad one anywhere by type, a bad range at
    its edge: exit 2 either way)."""
    from fpirhc.runs.prepare import SweepError

    assert plan(["cost.M=range(1,100001)", "T=0.05"], full_check=0).count == 100000
    with pytest.raises(SweepError, match="cost.M"):
        plan(["cost.M=range(-3,5000)", "T=0.05"], full_check=0)  # M <= 0 only at the low end
    with pytest.raises(SweepError, match="optimizer.iterations"):
        plan(["optimizer.iterations=range(-1,3000)", "T=0.05"], full_check=0)

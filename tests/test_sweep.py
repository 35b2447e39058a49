"""fpirhc.sweep: config composition (in-process) and real multiruns in subprocesses (slow)."""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from fpirhc.runs import hydra as _hydra
from fpirhc.runs import store as st
from fpirhc.runs.config import SimulationConfig, apply_overrides, flatten
from fpirhc.runs.hydra import register_configs
from fpirhc.results.paper import PAPER_SCENARIOS
from fpirhc.runs.scenarios import SCENARIOS
from fpirhc.runs.sweep import SweepError, prepare

REPO = Path(__file__).resolve().parent.parent
# short jobs: fig9 preset, one internal step, a fraction of a second of simulated time
QUICK = ["scenario=fig9", "T=0.1", "optimizer.iterations=1"]
ENV = {**os.environ, "FPIRHC_NUMBA": "0", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
ENV.pop(st.STORE_ENV, None)


# ------------------------------------------------------------------------------------------ composition
@pytest.fixture()
def hydra_compose():
    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(_hydra.conf_dir()), version_base="1.3"):
        yield lambda *o: compose("config", overrides=list(o))
    GlobalHydra.instance().clear()


def test_conf_and_sweeps_are_the_repo_root_folders():
    assert _hydra.conf_dir() == REPO / "conf"
    assert _hydra.sweeps_dir() == REPO / "sweeps"


def test_one_scenario_yaml_per_preset_and_it_composes_to_exactly_the_preset(hydra_compose):
    files = sorted(p.stem for p in (REPO / "conf" / "scenario").glob("*.yaml"))
    assert files == sorted(SCENARIOS)
    for name in SCENARIOS:
        assert _hydra.job_config(hydra_compose(f"scenario={name}")) == SCENARIOS[name], name
    assert _hydra.job_config(hydra_compose()) == SCENARIOS["fig9"]  # default scenario, horizon 6
    assert SCENARIOS["fig9"].horizon == 6


def test_user_overrides_apply_on_top_of_the_preset_and_only_the_keys_set(hydra_compose):
    cfg = _hydra.job_config(hydra_compose("scenario=fig4", "cost.alpha_c=8", "+horizon=10", "T=0.5",
                                          "optimizer.iterations=3", "q0_offset=[0.01,0]"))
    want = apply_overrides(SCENARIOS["fig4"], {"cost.alpha_c": 8, "horizon": 10, "T": 0.5,
                                               "optimizer.iterations": 3, "q0_offset": [0.01, 0.0]})
    assert cfg == want
    assert cfg.cost.A_c == SCENARIOS["fig4"].cost.A_c == 1e-2 and cfg.cost.B_u == 0  # fig4's, not fig9's
    assert cfg.tracking == SCENARIOS["fig4"].tracking
    assert _hydra.job_config(hydra_compose("++horizon=20")).horizon == 20


def test_group_options_change_only_their_keys(hydra_compose):
    fig9 = SCENARIOS["fig9"]
    assert _hydra.job_config(hydra_compose("plant=decoupled")) == apply_overrides(fig9, {"plant.k12": 0.0})
    assert _hydra.job_config(hydra_compose("cost=untamed")) == apply_overrides(fig9, {"cost.tamed": False})
    assert _hydra.job_config(hydra_compose("optimizer=newton", "scenario=fig5")) == \
        apply_overrides(SCENARIOS["fig5"], {"optimizer.rule": "newton"})
    assert _hydra.job_config(hydra_compose("tracking=nonadaptive")).tracking.adaptive is False
    assert _hydra.job_config(hydra_compose("constraint=central")) == \
        apply_overrides(fig9, {"constraint.velocity": "central"})
    # every shipped option composes and validates on every scenario-independent basis
    from fpirhc.runs.config import _GROUPS
    assert sorted(p.name for p in (REPO / "conf").iterdir() if p.is_dir() and p.name not in ("hydra", "scenario")) \
        == sorted(_GROUPS)
    for g in _GROUPS:
        for p in (REPO / "conf" / g).glob("*.yaml"):
            _hydra.job_config(hydra_compose(f"{g}={p.stem}"))


def test_schema_mirrors_simulation_config_without_horizon(hydra_compose):
    cfg = hydra_compose()
    keys = {k for k in flatten_schema(cfg)}
    sim = set(flatten(SimulationConfig())) - {"horizon"}
    assert keys == sim | set(_hydra.RUNNER_KEYS)
    assert "horizon" not in cfg


def flatten_schema(cfg):
    from omegaconf import OmegaConf
    d = OmegaConf.to_container(cfg)
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            out[k] = v
    return out


def test_default_launcher_is_the_pool_launcher_with_two_jobs():
    # issue 12: the default is fpirhc's own pool launcher (it was Hydra's JoblibLauncher, n_jobs 2)
    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(_hydra.conf_dir()), version_base="1.3"):
        cfg = compose("config", return_hydra_config=True)
        joblib = compose("config", overrides=["hydra/launcher=joblib"], return_hydra_config=True)
    GlobalHydra.instance().clear()
    assert cfg.hydra.launcher._target_ == "hydra_plugins.fpirhc_launcher.pool_launcher.PoolLauncher"
    assert cfg.hydra.launcher.n_jobs == 2 and cfg.hydra.launcher.backend == "fork"
    assert joblib.hydra.launcher._target_.endswith("JoblibLauncher")  # Hydra's joblib launcher is still there
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN" and cfg.hydra.job.chdir is False


def test_the_mode_hydra_would_compose_a_config_for_is_the_confs_unless_overridden():
    """Hydra's main composes the whole config once only to read hydra.mode (Hydra.get_mode). known_mode answers
    with conf/config.yaml's MULTIRUN without that composition, unless an override names hydra.mode; it puts
    Hydra back afterwards. The answer is checked against Hydra's own get_mode on fpirhc's conf."""
    from hydra._internal.hydra import Hydra
    from hydra.types import RunMode

    register_configs()
    GlobalHydra.instance().clear()
    original = Hydra.get_mode
    with initialize_config_dir(str(_hydra.conf_dir()), version_base="1.3"):
        h = GlobalHydra.instance().hydra
        args = ["+horizon=6,10", "T=0.1"]
        assert h.get_mode("config", list(args)) == RunMode.MULTIRUN  # Hydra's own answer, composed
        with _hydra.known_mode(args):
            assert Hydra.get_mode is not original and h.get_mode("config", list(args)) == RunMode.MULTIRUN
        assert Hydra.get_mode is original
        with _hydra.known_mode([*args, "hydra.mode=RUN"]):  # an override of the mode: Hydra composes, as before
            assert Hydra.get_mode is original and h.get_mode("config", [*args, "hydra.mode=RUN"]) == RunMode.RUN
    GlobalHydra.instance().clear()


def test_prepare_expands_the_grid_like_hydra():
    args, jobs = prepare(["+horizon=6,10,20", "optimizer.iterations=1,21", "cost.alpha_c=6,8", "T=0.5"])
    assert len(jobs) == 12 and [j.num for j in jobs] == list(range(12))
    assert {(j.config.horizon, j.config.optimizer.iterations, j.config.cost.alpha_c) for j in jobs} == \
        {(h, i, a) for h in (6, 10, 20) for i in (1, 21) for a in (6.0, 8.0)}
    assert all(j.config.T == 0.5 and j.run_id == st.run_id(j.config) for j in jobs)
    assert len({j.run_id for j in jobs}) == 12
    _, jobs = prepare(["horizon=8"])  # plain horizon= is accepted too
    assert jobs[0].config.horizon == 8


def test_named_sweeps():
    _, jobs = prepare(["sweep=paper", "T=0.5"])
    assert [j.config.scenario for j in jobs] == list(PAPER_SCENARIOS)
    for j in jobs:
        assert j.config == apply_overrides(SCENARIOS[j.config.scenario], {"T": 0.5})
    _, jobs = prepare(["sweep=horizon_iterations"])
    assert len(jobs) == 27
    assert {(j.config.horizon, j.config.optimizer.iterations, j.config.optimizer.rule) for j in jobs} == \
        {(h, i, r) for h in (6, 10, 20) for i in (1, 21, 100) for r in ("transpose", "newton", "lm")}
    _, jobs = prepare(["sweep=cost_shape"])
    assert len(jobs) == 9 and all(j.config.cost.A_t == j.config.cost.A_c for j in jobs)
    assert {(j.config.cost.A_c, j.config.cost.alpha_t) for j in jobs} == \
        {(a, e) for a in (1e-3, 1e-2, 1e-1) for e in (4.0, 6.0, 8.0)}
    _, jobs = prepare(["sweep=horizon_iterations", "+horizon=6"])  # the user's key wins over the sweep's
    assert len(jobs) == 9 and {j.config.horizon for j in jobs} == {6}


BAD = [  # (arguments, text the one-line message must contain)
    (["stor=x"], "'stor' (did you mean 'store'?)"),
    (["cost.alpah_c=6"], "'cost.alpah_c' (did you mean 'cost.alpha_c'?)"),
    (["optimizer.iterations=abc"], "optimizer.iterations must be an integer"),
    (["T=abc"], "T must be a number"),
    (["+horizon=6,3"], "horizon=3 too short; allowed: an integer >= 4"),
    (["dt=0"], "dt=0.0 must be > 0"),
    (["T=-1"], "T=-1.0 must be > 0"),
    (["scenario=fig99"], "scenario='fig99' unknown; allowed: free_decoupled"),
    (["plant=foo"], "plant='foo' unknown; allowed: chain, coupled_vdp"),
    (["plant.name=foo"], "plant.name='foo' unknown; allowed: coupled_vdp, vdp_chain, vdp, chain, third_order"),
    (["sweep=nope"], "sweep='nope' unknown; allowed: cost_shape, dof_order, horizon_iterations, horizon_leverage, paper"),
    (["force=maybe"], "force='maybe' must be true or false"),
    (["hydra/launcher=bogus"], "hydra/launcher='bogus' unknown; allowed: basic, joblib, parallel, serial"),
    (["hydra/launcher=serial,parallel"], "sweeping over Hydra's own configuration is not supported"),
    (["T=0.1", "T=0"], "T=0.0 must be > 0"),  # the last of a repeated key wins, as in Hydra
    (["~T"], "deleting keys is not supported"),
    (["hydra.launcher.backend=bogus"], "hydra.launcher.backend='bogus' unknown; allowed: fork, loky, threading"),
    (["hydra.launcher.n_jobs=0"], "hydra.launcher.n_jobs=0 must be an integer >= 1, or -1"),
    (["hydra.launcher.chunk_size=0"], "hydra.launcher.chunk_size=0 must be an integer >= 1"),
    (["hydra.launcher.n_jobs=-2"], "hydra.launcher.n_jobs=-2 must be an integer >= 1, or -1"),
    (["hydra.launcher.n_jobs=1.5"], "hydra.launcher.n_jobs=1.5 must be an integer >= 1, or -1"),
    (["hydra.launcher.n_jobs=two"], "hydra.launcher.n_jobs='two' must be an integer >= 1, or -1"),
    (["hydra.launcher.batch_size=0"], "hydra.launcher.batch_size=0 must be an integer >= 1 or auto"),
    (["hydra.launcher.job_timeout=-1"], "hydra.launcher.job_timeout=-1 must be a number of seconds > 0, or null"),
    (["hydra.launcher.job_timeout=soon"], "hydra.launcher.job_timeout='soon' must be a number of seconds > 0"),
]


@pytest.mark.parametrize("args,msg", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_prepare_rejects_bad_input_in_one_line(args, msg):
    with pytest.raises(SweepError) as e:
        prepare(args)
    assert msg in str(e.value) and "\n" not in str(e.value)


# ------------------------------------------------------------------------------------------ subprocesses
def sweep(cwd, *args, env=None, timeout=240):
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=cwd, capture_output=True, text=True,
                       env={**ENV, **(env or {})}, timeout=timeout)
    p.wall = time.time() - t0
    return p


def listing(path: Path):
    """Every file under path with its size and mtime (to show a store was not touched)."""
    if not path.exists():
        return None
    return sorted((str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns) for p in path.rglob("*"))


HT = "T=0.5"
"""The simulated time of the three-horizon sweep and of the launchers' runs compared with it (T=1 took twice as
long: fig9 at N = 20 with 5 iterations, interpreted, 13 s a run; at 0.5 s the jobs still overlap in time)."""


@pytest.fixture(scope="module")
def horizon_sweep(tmp_path_factory):
    """python -m fpirhc.sweep +horizon=6,10,20 (joblib, 2 workers) into <cwd>/results."""
    cwd = tmp_path_factory.mktemp("sweep")
    p = sweep(cwd, "+horizon=6,10,20", "scenario=fig9", HT, "optimizer.iterations=5")
    return cwd, p


@pytest.mark.slow
def test_three_parallel_jobs_land_in_the_store(horizon_sweep):
    cwd, p = horizon_sweep
    assert p.returncode == 0, p.stdout + p.stderr
    runs = st.read_runs(cwd / "results")
    assert sorted(runs.horizon) == [6, 10, 20] and set(runs.status) == {"ok"}
    assert (runs["T"] == 0.5).all() and (runs["optimizer.iterations"] == 5).all()
    assert (runs["cost.alpha_c"] == 8.0).all() and (runs.scenario == "fig9").all()  # rest = the preset
    assert runs.rms_error.notna().all() and runs.n_steps.between(480, 501).all()  # whole horizons
    # the jobs ran in 2 worker processes, at the same time
    assert runs.pid.nunique() == 2 and os.getpid() not in set(runs.pid)
    iv = sorted(zip(runs.started, runs.finished, runs.pid))
    overlaps = [(a, b) for i, a in enumerate(iv) for b in iv[i + 1:] if a[2] != b[2] and b[0] < a[1] and a[0] < b[1]]
    assert overlaps, iv
    # steps / horizons readable, in the batch files the rows name
    steps, hz = st.read_steps(cwd / "results"), st.read_horizons(cwd / "results", horizon=20)
    assert set(steps.run_id) == set(runs.run_id) and len(steps) == runs.n_steps.sum()
    assert hz.run_id.nunique() == 1 and len(hz.eigenvalues.iloc[0]) > 0
    for ds in st.DATASETS:
        # one file per batch (here: each worker's chunks), every run's table in the file its row names
        assert {x.stem for x in (cwd / "results" / ds).glob("*.parquet")} == set(runs.batch)
    # output: a start and an end line per job, a summary
    out = p.stdout
    for h in (6, 10, 20):
        assert f"start    +horizon={h}" in out and f"ok       +horizon={h}" in out
    assert "ok 3 / cached 0 / diverged 0 / failed 0" in out
    # Hydra's own output stays outside the store; the pool launcher writes no .hydra folder per job (issue 12),
    # only each job's log, which holds that job's messages
    sweep_dirs = list(cwd.glob("multirun/*/*/multirun.yaml"))
    assert len(sweep_dirs) == 1 and not list(cwd.glob("multirun/**/.hydra"))
    for num, h in enumerate((6, 10, 20)):
        log = (sweep_dirs[0].parent / str(num) / "job.log").read_text()
        assert f"job {num} start    +horizon={h}" in log and f"job {num} ok       +horizon={h}" in log
    assert "sweep [" in p.stderr and "3/3 jobs" in p.stderr and "ETA" in p.stderr  # the sweep progress bar
    from fpirhc.runs.index import segments
    assert not list((cwd / "results").rglob("*.log")) and len(segments(cwd / "results")) == 1  # compacted at the end


@pytest.mark.slow
def test_rerun_is_cached_and_force_recomputes(horizon_sweep):
    cwd, p0 = horizon_sweep
    assert p0.returncode == 0
    before = listing(cwd / "results")
    p = sweep(cwd, "+horizon=6,10,20", "scenario=fig9", HT, "optimizer.iterations=5")
    assert p.returncode == 0, p.stderr
    assert p.stdout.count("already has a complete ok result") == 3
    assert "ok 0 / cached 3 / diverged 0 / failed 0" in p.stdout
    assert listing(cwd / "results") == before
    old = st.read_runs(cwd / "results").set_index("run_id")
    p = sweep(cwd, "+horizon=6,10", "scenario=fig9", HT, "optimizer.iterations=5", "force=true")
    assert p.returncode == 0, p.stderr
    assert "ok 2 / cached 0" in p.stdout
    new = st.read_runs(cwd / "results").set_index("run_id")
    assert set(new.index) == set(old.index)
    changed = new.finished > old.finished.reindex(new.index)
    assert sorted(new[changed].horizon) == [6, 10]


@pytest.mark.slow
def test_a_failing_job_is_recorded_while_the_others_land(tmp_path):
    p = sweep(tmp_path, "+horizon=6,10,20", *QUICK, "fail_at_horizon=10")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "ok 2 / cached 0 / diverged 0 / failed 1" in p.stdout
    runs = st.read_runs(tmp_path / "results").set_index("horizon")
    assert runs.loc[10, "status"] == "failed"
    assert "RuntimeError: forced failure" in runs.loc[10, "error"]
    assert "Traceback" in runs.loc[10, "traceback"] and "fail_at_horizon" in runs.loc[10, "traceback"]
    assert list(runs.loc[[6, 20], "status"]) == ["ok", "ok"]
    assert len(st.read_steps(tmp_path / "results", status="ok")) == runs.loc[[6, 20], "n_steps"].sum() > 0
    assert st.read_steps(tmp_path / "results", status="failed").empty  # a failure has no tables
    # a rerun without the fault computes only the failed run
    p = sweep(tmp_path, "+horizon=6,10,20", *QUICK)
    assert p.returncode == 0 and "ok 1 / cached 2 / diverged 0 / failed 0" in p.stdout, p.stdout
    assert set(st.read_runs(tmp_path / "results").status) == {"ok"}


@pytest.mark.slow
def test_a_diverging_job_keeps_what_it_recorded(tmp_path):
    p = sweep(tmp_path, *QUICK, "bound=0.001", "hydra/launcher=serial")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "ok 0 / cached 0 / diverged 1 / failed 0" in p.stdout
    runs = st.read_runs(tmp_path / "results")
    assert runs.status.tolist() == ["diverged"] and "left the bound" in runs.error.iloc[0]
    assert len(st.read_steps(tmp_path / "results")) == runs.n_steps.iloc[0] >= 1


@pytest.mark.slow
def test_sigkill_mid_write_leaves_no_readable_partial_file_and_a_rerun_completes(tmp_path):
    args = [*QUICK, "hydra/launcher=serial"]
    proc = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *args], cwd=tmp_path, env={
        **ENV, st.WRITE_DELAY_ENV: "60"}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.time() + 120
        tmps = []
        while time.time() < deadline and not tmps:
            tmps = [q for q in (tmp_path / "results").rglob(".*.tmp") if q.stat().st_size > 0] \
                if (tmp_path / "results").exists() else []
            time.sleep(0.05)
        assert tmps, "the job never started writing"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    store = st.Store(tmp_path / "results")
    for q in (tmp_path / "results").rglob("*.parquet"):
        pq.read_table(q)  # every final-named file is complete
    for q in tmps:
        with pytest.raises(Exception):
            pq.read_table(q)  # the partial file has no footer, and a hidden temp name
    assert store.runs().empty and store.steps().empty
    p = sweep(tmp_path, *args)
    assert p.returncode == 0 and "ok 1 / cached 0" in p.stdout, p.stdout + p.stderr
    assert store.runs().status.tolist() == ["ok"] and len(store.steps()) == 100
    assert "100% 25/25 horizons" in p.stderr  # single job: the progress bar
    assert not list((tmp_path / "results").rglob("*.tmp")) and not list((tmp_path / "results" / "locks").iterdir())


SUBPROCESS_BAD = [
    (["stor=x"], "stor"), (["optimizer.iterations=abc"], "optimizer.iterations"), (["+horizon=6,10,3"], "horizon"),
    (["dt=0"], "dt"), (["T=0"], "T"), (["scenario=fig99"], "scenario"), (["plant.name=foo"], "plant.name"),
    (["plant=foo"], "plant"), (["cost.alpah_c=6,8"], "cost.alpah_c"),
]


@pytest.mark.slow
def test_bad_input_exits_2_with_one_line_and_touches_nothing(tmp_path):
    store = tmp_path / "results"
    (store / "runs").mkdir(parents=True)
    (store / "runs" / "keep.txt").write_text("x")
    before = listing(store)
    for args, key in SUBPROCESS_BAD:
        p = sweep(tmp_path, *args, *([] if any(a.startswith("T=") for a in args) else ["T=0.1"]))
        assert p.returncode == 2, (args, p.stdout, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fpirhc.sweep: error:") and key in lines[0], lines
        assert "allowed" in lines[0] or "must be" in lines[0] or "did you mean" in lines[0], lines
        assert p.stdout == ""
        assert listing(store) == before and not (tmp_path / "multirun").exists()


@pytest.mark.slow
def test_submitit_local_gives_the_same_runs_table(horizon_sweep, tmp_path):
    cwd, p0 = horizon_sweep
    assert p0.returncode == 0
    p = sweep(tmp_path, "+horizon=6,10,20", "scenario=fig9", HT, "optimizer.iterations=5",
              "hydra/launcher=submitit_local", f"store={tmp_path / 'sub'}")
    assert p.returncode == 0, p.stdout + p.stderr
    a = st.read_runs(cwd / "results")
    b = st.read_runs(tmp_path / "sub")
    assert b.run_id.tolist() == a.run_id.tolist() and b.status.tolist() == a.status.tolist()
    cfg_cols = [c for c in flatten(SimulationConfig())]
    pd.testing.assert_frame_equal(a[["run_id"] + cfg_cols], b[["run_id"] + cfg_cols])
    assert (b.n_steps == a.n_steps).all()
    pd.testing.assert_series_equal(a.rms_error, b.rms_error)  # deterministic simulation, same numbers
    assert not (tmp_path / "results").exists()                  # store=PATH was honoured


def _same_runs_table(a, b):
    assert b.run_id.tolist() == a.run_id.tolist() and b.status.tolist() == a.status.tolist()
    cfg_cols = [c for c in flatten(SimulationConfig())]
    pd.testing.assert_frame_equal(a[["run_id"] + cfg_cols], b[["run_id"] + cfg_cols])
    assert (b.n_steps == a.n_steps).all() and b.overrides.tolist() == a.overrides.tolist()
    pd.testing.assert_series_equal(a.rms_error, b.rms_error)  # deterministic simulation, same numbers


@pytest.mark.slow
def test_dask_backend_on_a_local_cluster_gives_the_same_runs_table(horizon_sweep, tmp_path):
    pytest.importorskip("distributed", reason="the [dask] extra (in [dev], so CI runs this)")
    cwd, p0 = horizon_sweep
    assert p0.returncode == 0
    p = sweep(tmp_path, "+horizon=6,10,20", "scenario=fig9", HT, "optimizer.iterations=5",
              "hydra.launcher.backend=dask", f"store={tmp_path / 'dask'}")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "ok 3 / cached 0 / diverged 0 / failed 0" in p.stdout and "3/3 jobs" in p.stderr
    a, b = st.read_runs(cwd / "results"), st.read_runs(tmp_path / "dask")
    _same_runs_table(a, b)
    assert os.getpid() not in set(b.pid) and not set(b.pid) & set(a.pid)  # dask's own worker processes
    assert "[HYDRA]" not in p.stdout  # distributed's chatter kept out
    p = sweep(tmp_path, "+horizon=6,10,20", "scenario=fig9", HT, "optimizer.iterations=5",
              "hydra.launcher.backend=dask", f"store={tmp_path / 'dask'}")
    assert p.returncode == 0 and "ok 0 / cached 3" in p.stdout  # cached: found without starting a cluster


@pytest.mark.slow
def test_chunked_submitit_packs_configs_into_array_tasks(horizon_sweep, tmp_path):
    cwd, p0 = horizon_sweep
    assert p0.returncode == 0
    p = sweep(tmp_path, "+horizon=6,10,20", "scenario=fig9", HT, "optimizer.iterations=5",
              "hydra/launcher=submitit_local_chunked", "hydra.launcher.chunk_size=2", f"store={tmp_path / 'sub'}")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "3 jobs in 2 array tasks (chunk_size=2)" in p.stdout + p.stderr
    a, b = st.read_runs(cwd / "results"), st.read_runs(tmp_path / "sub")
    _same_runs_table(a, b)
    pid = b.set_index("horizon").pid
    assert pid[6] == pid[10] != pid[20]  # jobs 0 and 1 in one task, job 2 in the other
    # each task ran its jobs as one chunk: both composed (Hydra's job folders written) before either computed
    sweep_dir = tmp_path / re.search(r"sweep output dir (\S+)", p.stdout + p.stderr).group(1)
    started = b.set_index("horizon").started
    composed = (sweep_dir / "1" / ".hydra" / "hydra.yaml").stat().st_mtime
    assert composed < started[6].timestamp() < started[10].timestamp()
    from omegaconf import OmegaConf
    ids = [OmegaConf.load(sweep_dir / str(n) / ".hydra" / "hydra.yaml").hydra.job.id for n in range(3)]
    assert len(set(ids)) == 3, ids  # each job its own hydra.job.id (the task's id alone is shared)
    assert ids[0].rsplit(".", 1)[0] == ids[1].rsplit(".", 1)[0] != ids[2].rsplit(".", 1)[0]


def test_a_chunked_array_task_is_checkpointable_as_submitits_tasks_are():
    """submitit requeues a timed-out task only if its callable has ``checkpoint`` (it resubmits what that
    returns): the chunk task's is itself with the same chunk, and it survives the pickling a requeue does."""
    import pickle

    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from hydra_plugins.fpirhc_launcher.chunked_submitit import LocalChunkedLauncher, _ChunkTask

    task = _ChunkTask(LocalChunkedLauncher(chunk_size=2, submitit_folder="x"))
    delayed = pickle.loads(pickle.dumps(task.checkpoint([("a",), ("b",)])))
    assert isinstance(delayed.function, _ChunkTask) and hasattr(delayed.function, "checkpoint")
    assert delayed.args == ([("a",), ("b",)],) and delayed.function.launcher.chunk_size == 2


def test_the_chunked_launcher_checks_a_task_from_20_ms_doubling_to_submitits_1_s(monkeypatch):
    """submitit's own wait sleeps 1 s between checks; the launcher checks ``done()`` after 20, 40, 80 ... ms, never
    more than 1 s apart, and stops at the first True. A task with no ``done()``, or whose ``done()`` raises, is
    left to its ``results()`` (which waits as submitit does)."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    import hydra_plugins.fpirhc_launcher.chunked_submitit as cs

    pauses = []
    monkeypatch.setattr(cs.time, "sleep", pauses.append)

    class Task:
        calls = 0

        def done(self):
            self.calls += 1
            return self.calls > 9

    t = Task()
    cs._wait(t)
    assert t.calls == 10 and pauses == [0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.0, 1.0, 1.0]
    pauses.clear()

    class Broken:
        def done(self):
            raise OSError("sacct: unreachable")

    cs._wait(Broken())
    cs._wait(object())
    assert pauses == []


@pytest.mark.slow
def test_built_wheel_runs_from_another_directory(tmp_path):
    """Build the wheel, install it (no deps) into a fresh venv that sees .venv's packages, sweep elsewhere."""
    import shutil
    src, dist = tmp_path / "src", tmp_path / "dist"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        if (REPO / name).exists():
            shutil.copy(REPO / name, src / name)
    for name in ("fpirhc", "conf", "sweeps", "hydra_plugins"):  # a copy: the build leaves the checkout alone
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    b = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(dist)],
                       capture_output=True, text=True, timeout=300)
    if b.returncode != 0:
        pytest.fail(f"wheel build failed: {b.stderr[-2000:]}")
    wheel = next(dist.glob("fpirhc-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    deps = [q for q in sys.path if q.endswith("site-packages")]
    Path(site, "zz_deps.pth").write_text("\n".join(deps) + "\n")  # dependencies only: the wheel comes first
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                    str(wheel)], check=True, capture_output=True, timeout=300)
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run([str(py), "-c", "import fpirhc, fpirhc.runs.hydra as h; print(fpirhc.__file__); "
                            "print(h.conf_dir()); print(h.sweeps_dir())"], cwd=work, capture_output=True,
                           text=True, check=True, env=ENV).stdout.split()
    assert all(w.startswith(str(venv)) for w in where), where
    p = subprocess.run([str(py), "-m", "fpirhc.sweep", "+horizon=6,10", *QUICK], cwd=work, capture_output=True,
                       text=True, env=ENV, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    assert sorted(st.read_runs(work / "results").horizon) == [6, 10]
    p = subprocess.run([str(py), "-m", "fpirhc.sweep", "sweep=nope"], cwd=work, capture_output=True, text=True,
                       env=ENV)
    assert p.returncode == 2 and "cost_shape, dof_order, horizon_iterations, horizon_leverage, paper" in p.stderr
    p = subprocess.run([str(py), "-c", "from fpirhc.runs.sweep import prepare; print(len(prepare(['sweep=paper'])[1]))"],
                       cwd=work, capture_output=True, text=True, env=ENV, check=True)
    assert p.stdout.strip() == str(len(PAPER_SCENARIOS))
    # Hydra's plugin-author suites against the wheel's plugins (found by Hydra's scan of the installed package);
    # the only run of the chunked-2 and fpirhc-sweeper cases (tests/test_hydra_plugins.py runs the others)
    import shutil as _sh
    _sh.copy(REPO / "tests" / "hydra_suites.py", work / "test_hydra_suites.py")
    p = subprocess.run([str(py), "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:warnings", "test_hydra_suites.py",
                        "-k", "discovered or chunked-2 or fpirhc-sweeper"], cwd=work, capture_output=True, text=True,
                       env=ENV, timeout=1200)
    assert p.returncode == 0 and re.search(r"\b22 passed", p.stdout), p.stdout[-3000:] + p.stderr[-2000:]
    assert "/site-packages/hydra_plugins/fpirhc_launcher" in subprocess.run(
        [str(py), "-c", "import hydra_plugins.fpirhc_launcher as m; print(m.__file__)"], cwd=work,
        capture_output=True, text=True, env=ENV, check=True).stdout and str(venv) in where[0]


def test_main_in_process_with_the_serial_launcher(tmp_path, monkeypatch, capsys):
    """main() is callable from Python: exit codes, cached reruns, argv and env restored."""
    from fpirhc.runs.sweep import main
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FPIRHC_NUMBA", "0")
    argv = list(sys.argv)
    assert main(["+horizon=6,10", *QUICK, "hydra/launcher=serial", "store=s"]) == 0
    assert sys.argv == argv and "FPIRHC_PROGRESS" not in os.environ
    runs = st.read_runs(tmp_path / "s")
    assert sorted(runs.horizon) == [6, 10] and set(runs.pid) == {os.getpid()}
    assert main(["+horizon=6,10", *QUICK, "hydra/launcher=serial", "store=s"]) == 0
    assert "ok 0 / cached 2" in capsys.readouterr().out
    assert main(["+horizon=6,10", *QUICK, "hydra/launcher=serial", "store=s", "fail_at_horizon=6",
                 "force=true"]) == 1
    assert main(["+horizon=2", "store=s"]) == 2
    # the forced recompute of horizon 6 failed: its stored result is kept, not hidden by a failed row
    assert st.read_runs(tmp_path / "s").set_index("horizon").status.to_dict() == {6: "ok", 10: "ok"}


@pytest.mark.slow
def test_two_jobs_with_the_same_config_never_write_the_same_file(tmp_path):
    p = sweep(tmp_path, "+horizon=6,6", "scenario=fig9", "T=1", "optimizer.iterations=5")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "(1 duplicate configs)" in p.stdout
    assert "ok 1 / cached 1" in p.stdout or ("ok 1 / cached 0" in p.stdout and "locked 1" in p.stdout), p.stdout
    assert "being computed by pid" in p.stdout or "complete ok result" in p.stdout or "meanwhile" in p.stdout
    runs = st.read_runs(tmp_path / "results")
    assert len(runs) == 1 and runs.status.tolist() == ["ok"]
    assert [len(list((tmp_path / "results" / ds).glob("*.parquet"))) for ds in st.DATASETS] == [1, 1, 1]


@pytest.mark.parametrize("args", [
    ["sweep=horizon_iterations"], ["sweep=cost_shape"], ["sweep=paper", "T=0.5"],
    ["scenario=fig4,fig9", "plant=decoupled,preset", "+horizon=6,8", "q0_offset=[0.01,0],[0,0]",
     "cost.A_t=${cost.A_c}", "cost=untamed"],
])
def test_fast_validation_composes_exactly_like_hydra(args):
    _, fast = prepare(args)
    _, full = prepare(args, fast=False)
    assert [j.config for j in fast] == [j.config for j in full]
    assert [j.run_id for j in fast] == [j.run_id for j in full]


def test_help_shows_the_effective_values_of_the_chosen_scenario(tmp_path, monkeypatch, capsys):
    import yaml

    from fpirhc.runs.sweep import main
    monkeypatch.chdir(tmp_path)
    assert main(["scenario=fig5", "T=2", "--help"]) == 0
    out = capsys.readouterr().out
    body = out.split("== Config: the values a job runs with", 1)[1].split("\n", 1)[1].split("\n== ", 1)[0]
    shown = yaml.safe_load(body)
    want = apply_overrides(SCENARIOS["fig5"], {"T": 2.0})
    flat = {}
    for g, d in shown.items():
        flat.update({f"{g}.{k}": v for k, v in d.items()} if isinstance(d, dict) else {g: d})
    lists = lambda d: {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in d.items()}  # noqa: E731
    assert lists(flat) == lists(flatten(want)) and flat["T"] == 2.0
    assert "horizon" in flat and "null" not in body
    assert main(["scenario=nope", "--help"]) == 2 and not list(tmp_path.iterdir())


def test_a_store_that_cannot_be_written_stops_the_sweep_before_anything_starts(tmp_path, monkeypatch, capsys):
    from fpirhc.runs.sweep import main
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    assert st.check_writable(tmp_path / "afile" / "s") == f"{tmp_path / 'afile'} is not a folder"
    (tmp_path / "s" / "runs").mkdir(parents=True)
    (tmp_path / "s" / "steps").write_text("x")
    assert st.check_writable(tmp_path / "s") == f"{tmp_path / 's' / 'steps'} is not a folder"
    assert st.check_writable(tmp_path / "new" / "deeper") == ""
    before = listing(tmp_path)
    assert main([*QUICK, "store=afile/s"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot be written" in err[0] and "afile is not a folder" in err[0]
    assert listing(tmp_path) == before  # no multirun/, no store


def test_kernels_warmed_once_in_the_driver_before_a_multi_job_pool_starts(tmp_path, monkeypatch):
    from fpirhc.runs import jobs as _jobs
    from fpirhc.runs import warm as _warm
    calls = []
    monkeypatch.setattr(_warm, "_warm_kernels", lambda: calls.append(os.getpid()) or 1.0)
    monkeypatch.setattr(_warm, "_WARM", {})
    cfgs = [apply_overrides(SCENARIOS["fig9"], {"T": 0.05, "horizon": h}) for h in (6, 7)]
    specs = [_jobs.JobSpec(i, [], c, st.run_id(c), str(tmp_path / "s")) for i, c in enumerate(cfgs)]
    _warm.start_pool_early(["hydra/launcher=serial"], specs)      # one job at a time: no warm-up
    _warm.start_pool_early(["hydra.launcher.backend=threading"], specs[:1])  # a single job to compute
    assert calls == []
    _warm.start_pool_early(["hydra.launcher.backend=threading"], specs)
    _warm.start_pool_early(["hydra.launcher.backend=threading"], specs)
    assert calls == [os.getpid()]                                    # once, in this (the driver's) process


def test_fork_pool_starts_early_once_the_kernel_cache_is_written(tmp_path, monkeypatch):
    from fpirhc.runs import jobs as _jobs
    from fpirhc.runs import launcher as _launcher
    from fpirhc.runs import warm as _warm
    warmed, forked = [], []
    monkeypatch.setattr(_warm, "_warm_kernels", lambda: warmed.append(os.getpid()) or 1.0)
    monkeypatch.setattr(_warm, "_WARM", {})
    monkeypatch.setattr(_launcher, "fork_early", lambda n, config=None: forked.append((n, config)))
    cfgs = [apply_overrides(SCENARIOS["fig9"], {"T": 0.05, "horizon": h}) for h in (6, 7)]
    specs = [_jobs.JobSpec(i, [], c, st.run_id(c), str(tmp_path / "s")) for i, c in enumerate(cfgs)]
    monkeypatch.setattr(_warm, "kernels_cached", lambda: False)  # a cold cache: compile once, here
    _warm.start_pool_early([], specs)
    assert warmed == [os.getpid()] and forked == []
    monkeypatch.setattr(_warm, "kernels_cached", lambda: True)   # written: the workers load it themselves
    _warm.start_pool_early([], specs)
    assert warmed == [os.getpid()] and forked == [(2, cfgs[0])]


def test_early_fork_workers_load_scipys_blas_with_one_thread():
    import subprocess
    import sys

    code = ("from fpirhc.runs import launcher as L, pool as P\n"
            "import os\n"
            "def probe(chunk):\n"
            "    import scipy.linalg\n"
            "    from threadpoolctl import threadpool_info\n"
            "    return [{'t': sorted({i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'})}]\n"
            "L.fork_early(2)\n"
            "print([o['t'] for _, outs in P._fork_results(iter([[0], [1]]), 2, probe, P.Chunker(2)) for o in outs])\n"
            "L.shutdown()\n")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[[1], [1]]"


def test_prepare_takes_every_config_group_as_a_sweep_axis():
    from fpirhc.runs.prepare import prepare

    _, jobs = prepare(["scenario=fig4", "T=0.5", "constraint=central,backward", "optimizer=transpose"])
    assert sorted(j.config.constraint.velocity for j in jobs) == ["backward", "central"]


def test_a_dead_array_task_does_not_stop_the_wait_for_the_others(tmp_path):
    """The chunked launcher waits for every task; a task that ended without results (scancel, a killed node)
    gives its own jobs FAILED returns saying why, and the other tasks' returns are all kept."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from hydra.core.utils import JobReturn, JobStatus
    from hydra_plugins.fpirhc_launcher.chunked_submitit import _gather

    class Task:
        def __init__(self, job_id, returns=None):
            self.job_id, self._returns, self.waited = job_id, returns, False

        def results(self):
            self.waited = True
            if self._returns is None:
                raise RuntimeError("Job 7_0 (task: 0) with path ... has not produced any output (state: CANCELLED)")
            return [self._returns]

    chunks = [[(["+horizon=6"], "k", 0, "j0", {}), (["+horizon=10"], "k", 1, "j1", {})],
              [(["+horizon=20"], "k", 2, "j2", {})]]
    ok = JobReturn(overrides=["+horizon=20"], status=JobStatus.COMPLETED, _return_value="ok")
    tasks = [Task("7_0"), Task("7_1", [ok])]
    out = _gather(tasks, chunks, tmp_path)
    assert all(t.waited for t in tasks) and len(out) == 3 and out[2] is ok
    assert [r.status for r in out[:2]] == [JobStatus.FAILED] * 2 and out[0].overrides == ["+horizon=6"]
    assert "array task 7_0 ended without results" in str(out[0]._return_value)
    assert "CANCELLED" in str(out[1]._return_value) and out[1].working_dir == str(tmp_path / "1")


@pytest.mark.slow
def test_dask_against_a_scheduler_and_two_worker_processes_on_loopback(tmp_path):
    """The cluster path for real: a dask scheduler and two worker processes started here on 127.0.0.1 (as on
    a cluster: ``dask scheduler`` / ``dask worker``), the sweep sent to the scheduler's address; every run is
    computed by those workers and stored; a cached rerun starts nothing; the processes are stopped by id. An
    n_jobs above this machine's cap is not refused: it starts nothing here."""
    pytest.importorskip("distributed", reason="the [dask] extra (in [dev], so CI runs this)")
    import socket

    from distributed import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], env=ENV, cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                           "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--no-nanny"],
                                          env=ENV, cwd=tmp_path, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, start_new_session=True))
        with Client(address, timeout=120) as client:
            client.wait_for_workers(2, timeout=300)
            workers = set(client.run(os.getpid).values())
        assert workers == {p.pid for p in procs[1:]}
        from fpirhc.runs.validate import max_workers

        # n_jobs above this machine's cap: with an address it starts nothing here (the cluster's workers run)
        args = ["+horizon=6,10,20", *QUICK, "hydra.launcher.backend=dask", f"hydra.launcher.address={address}",
                f"hydra.launcher.n_jobs={max_workers() + 1}", f"store={tmp_path / 's'}"]
        p = sweep(tmp_path, *args, timeout=900)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "ok 3 / cached 0 / diverged 0 / failed 0" in p.stdout
        runs = st.read_runs(tmp_path / "s")
        assert sorted(runs.horizon) == [6, 10, 20] and set(runs.pid) <= workers
        p = sweep(tmp_path, *args)
        assert p.returncode == 0 and "ok 0 / cached 3" in p.stdout
    finally:
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)

"""hydra/sweeper=optuna (issue 24): searches through the sweep CLI, every trial an ordinary stored run.

The bad-input tests run the driver in-process (nothing starts); the searches run ``python -m fpirhc.sweep`` in
subprocesses, two trials at a time on the two-worker pool (hydra.sweeper.n_jobs=2, hydra.launcher.n_jobs=2),
short jobs, the method interpreted (FPIRHC_NUMBA=0, as in tests/test_sweep.py: no kernel compilation).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")
pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")

from fpirhc.runs import store as st  # noqa: E402
from fpirhc.runs.tune import load_study, study_storage  # noqa: E402

QUICK = ["scenario=fig9", "T=0.1", "optimizer.iterations=1"]
SEARCH = ["hydra/sweeper=optuna", "hydra.sweeper.n_jobs=2", "hydra.launcher.n_jobs=2", "hydra.sweeper.sampler.seed=1"]
ENV = {**os.environ, "FPIRHC_NUMBA": "0", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
ENV.pop(st.STORE_ENV, None)


def sweep(cwd, *args, timeout=900):
    """The CLI in a subprocess (the timeout is a hang guard only: a cold start imports and composes first)."""
    return subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=cwd, capture_output=True, text=True,
                          env=ENV, timeout=timeout)


def trials_of(store: Path, name: str):
    study = load_study(study_storage(store, name), name)
    assert study is not None, name
    return study, study.get_trials(deepcopy=False)


def stored(store: Path):
    return st.read_runs(store).set_index("run_id")


# ------------------------------------------------------------------------------------------ bad input: exit 2
@pytest.mark.parametrize("bad, says", [
    ("cost.A_c=interval(0.005,0.0005)", "needs low < high"),
    ("cost.A_c=interval(0.001,0.001)", "needs low < high"),
    ("cost.A_c=tag(log, interval(0, 0.01))", "log-scale interval needs low > 0"),
    ("cost.A_c=tag(logg, interval(0.001, 0.01))", "unknown tag"),
    ("cost.A_c=interval(0.001,inf)", "finite"),
    ("cost.M=interval(-1.0,1.0)", "cost.M"),            # the config refuses a corner of the space
    ("optimizer.iterations=int(interval(-3,5))", "optimizer.iterations"),
    ("cost.nope=interval(0.1,1.0)", "nope"),
    ("optimizer.rule=choice(transpose,nope)", "nope"),
])
def test_bad_search_space_is_one_line_exit_2_and_the_store_untouched(tmp_path, monkeypatch, capsys, bad, says):
    from fpirhc.runs.sweep import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "s").mkdir()
    assert main(["hydra/sweeper=optuna", "hydra.sweeper.n_trials=2", "store=s", *QUICK, bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err
    assert list((tmp_path / "s").iterdir()) == []  # no studies/ folder, no runs
    assert not (tmp_path / "multirun").exists()


@pytest.mark.parametrize("bad, says", [
    ("objective=rms_eror", "did you mean rms_error"),
    ("objective.direction=up", "minimize, maximize"),
    ("objective.failed=nan", "objective.failed"),
    ("objective.weight=2", "unknown key"),
    ("hydra.sweeper.n_trials=0", "n_trials"),
])
def test_bad_objective_or_trials_is_exit_2(tmp_path, monkeypatch, capsys, bad, says):
    from fpirhc.runs.sweep import main

    monkeypatch.chdir(tmp_path)
    assert main(["hydra/sweeper=optuna", "cost.A_c=interval(0.001,0.002)", "store=s", *QUICK, bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err
    assert not (tmp_path / "s").exists()


def test_a_search_needs_a_search_space_and_the_last_override_of_a_key_wins(tmp_path, monkeypatch, capsys):
    from fpirhc.runs.sweep import main

    monkeypatch.chdir(tmp_path)
    assert main(["hydra/sweeper=optuna", "cost.A_c=interval(0.001,0.002)", "cost.A_c=0.001", "store=s", *QUICK]) == 2
    assert "needs a search space" in capsys.readouterr().err


def test_a_grid_sweep_names_the_search_sweeper_for_interval(tmp_path, monkeypatch, capsys):
    from fpirhc.runs.sweep import main

    monkeypatch.chdir(tmp_path)
    assert main(["cost.A_c=interval(0.001,0.002)", "store=s", *QUICK]) == 2
    assert "hydra/sweeper=optuna" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ searches
@pytest.fixture(scope="module")
def search(tmp_path_factory):
    """A 4-trial search over a log interval, two at a time; then the same command resumed to 6 trials."""
    cwd = tmp_path_factory.mktemp("tune")
    args = [*SEARCH, "cost.A_c=tag(log, interval(0.0005, 0.005))", "hydra.sweeper.study_name=small", *QUICK]
    first = sweep(cwd, *args, "hydra.sweeper.n_trials=4")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    study, trials = trials_of(cwd / "results", "small")
    before = {t.number: (t.params, t.values, t.user_attrs.get("run_id")) for t in trials}
    second = sweep(cwd, *args, "hydra.sweeper.n_trials=6")
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    return cwd, first, second, before


def test_search_stores_every_trial_as_a_run_and_tells_its_stored_metric(search):
    cwd, first, _, before = search
    assert sorted(before) == [0, 1, 2, 3]
    runs = stored(cwd / "results")
    for params, values, rid in before.values():
        assert rid in runs.index and runs.loc[rid, "status"] == "ok"
        assert runs.loc[rid, "cost.A_c"] == pytest.approx(params["cost.A_c"], rel=1e-12)
        assert values == [pytest.approx(float(runs.loc[rid, "rms_error"]), rel=1e-12)]
    assert "study small: 4 trial(s) to run (0 of 4 done before)" in first.stdout
    assert "best trial:" in first.stdout
    out = first.stdout + first.stderr
    assert out.count("] job ") >= 4 and "trial (job" in out  # each job's log lines and each trial's value


def test_resumed_study_runs_only_the_missing_trials(search):
    cwd, _, second, before = search
    study, trials = trials_of(cwd / "results", "small")
    assert len(trials) == 6 and all(t.state.name == "COMPLETE" for t in trials)
    for t in trials[:4]:  # the first four untouched, not run again
        assert (t.params, t.values, t.user_attrs.get("run_id")) == before[t.number]
    # nor asked again: the seeded sampler of a resumed study does not replay its first draws (seed + trials so far)
    assert all(t.params not in [p for p, _, _ in before.values()] for t in trials[4:])
    assert all(t.user_attrs["status"] == "ok" for t in trials[4:])
    assert "2 trial(s) to run (4 of 6 done before)" in second.stdout
    assert len(stored(cwd / "results")) == len({t.user_attrs["run_id"] for t in trials})


def test_a_killed_trial_is_asked_again_and_cached_trials_return_the_stored_value(tmp_path):
    """A grid stores two configs; a search over exactly them finds every trial cached (no new run) with the
    stored rms_error; a trial left RUNNING (a killed study) is failed and its parameters asked first."""
    g = sweep(tmp_path, "cost.A_c=0.001,0.002", *QUICK)
    assert g.returncode == 0, g.stderr[-2000:]
    store = tmp_path / "results"
    runs = stored(store)
    assert len(runs) == 2
    (store / "studies").mkdir()
    study = optuna.create_study(study_name="cached", storage=study_storage(store, "cached"))
    study.set_user_attr("objective", ["rms_error"])
    killed = study.ask()
    killed.suggest_categorical("cost.A_c", [0.001, 0.002])  # left RUNNING, as by a killed driver
    p = sweep(tmp_path, *SEARCH, "cost.A_c=choice(0.001,0.002)", "hydra.sweeper.study_name=cached",
              "hydra.sweeper.n_trials=3", *QUICK)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    _, trials = trials_of(store, "cached")
    assert trials[0].state.name == "FAIL"
    assert trials[1].params == killed.params  # asked again first
    done = [t for t in trials if t.state.name == "COMPLETE"]
    assert len(done) == 3
    after = stored(store)
    assert len(after) == 2 and list(after["batch"]) == list(runs["batch"])  # nothing recomputed
    for t in done:
        assert t.user_attrs["status"] == "cached"
        rid = t.user_attrs["run_id"]
        assert t.values == [float(runs.loc[rid, "rms_error"])]
    assert "cached 3" in p.stdout


def test_a_study_killed_mid_batch_resumes_with_the_same_name(tmp_path):
    """The driver killed (SIGKILL to its process group) while a batch of two trials is writing its runs: the
    same command again fails the two trials left RUNNING, asks their parameters first and completes the study."""
    args = [*SEARCH, "cost.A_c=tag(log, interval(0.0005, 0.005))", "hydra.sweeper.study_name=killed", *QUICK]
    first = sweep(tmp_path, *args, "hydra.sweeper.n_trials=2")
    assert first.returncode == 0, first.stderr[-2000:]
    storage = study_storage(tmp_path / "results", "killed")
    proc = subprocess.Popen([sys.executable, "-m", "fpirhc.sweep", *args, "hydra.sweeper.n_trials=4"], cwd=tmp_path,
                            env={**ENV, st.WRITE_DELAY_ENV: "60"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline, running = time.time() + 600, []
        while time.time() < deadline and len(running) < 2 and proc.poll() is None:
            time.sleep(0.5)
            study = load_study(storage, "killed")
            # a trial is RUNNING from Optuna's ask(), its parameters are written a moment later: wait for both
            running = [t for t in study.get_trials(deepcopy=False) if t.state.name == "RUNNING" and t.params]
        assert len(running) == 2, "the second batch never started"
        time.sleep(2.0)  # into the (delayed) write of their runs
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    running = [t for t in load_study(storage, "killed").get_trials() if t.state.name == "RUNNING"]
    asked = [dict(t.params) for t in running]  # as the killed driver left them in the study's storage
    assert len(asked) == 2 and all(asked), asked
    again = sweep(tmp_path, *args, "hydra.sweeper.n_trials=4")
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "2 trial(s) to run (2 of 4 done before)" in again.stdout
    _, trials = trials_of(tmp_path / "results", "killed")
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE", "FAIL", "FAIL", "COMPLETE", "COMPLETE"]
    assert [dict(t.params) for t in trials[4:]] == asked  # the killed trials' parameters, asked first
    runs = stored(tmp_path / "results")
    assert len(runs) == 4 and all(t.user_attrs["run_id"] in runs.index for t in trials if t.state.name == "COMPLETE")


def test_multi_objective_study_returns_a_pareto_front_and_the_study_report(tmp_path):
    p = sweep(tmp_path, *SEARCH, "cost.A_c=tag(log, interval(0.0001, 0.1))", "optimizer.A=tag(log, interval(1e-4, 1e-1))",
              "objective=[rms_error,max_abs_F]", "hydra.sweeper.study_name=mo", "hydra.sweeper.n_trials=6", *QUICK)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    study, trials = trials_of(tmp_path / "results", "mo")
    assert [d.name for d in study.directions] == ["MINIMIZE", "MINIMIZE"]
    done = [t for t in trials if t.state.name == "COMPLETE"]
    assert len(done) == 6 and all(len(t.values) == 2 for t in done)
    runs = stored(tmp_path / "results")
    for t in done:
        r = runs.loc[t.user_attrs["run_id"]]
        assert t.values == [pytest.approx(float(r["rms_error"])), pytest.approx(float(r["max_abs_F"]))]
    front = study.best_trials
    assert front and "Pareto front" in p.stdout

    def dominates(a, b):
        return all(x <= y for x, y in zip(a.values, b.values)) and a.values != b.values

    assert not any(dominates(o, f) for f in front for o in done)  # nothing beats a front member
    assert all(any(dominates(f, o) for f in front) for o in done if o not in front)
    from fpirhc.results.study import best_trials, study_frames

    frame, metrics, dirs = study_frames(tmp_path / "results", "mo")
    assert sorted(best_trials(frame, metrics, dirs)["number"]) == sorted(t.number for t in front)
    a = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "study", "mo", "--store", str(tmp_path / "results")],
                       capture_output=True, text=True, env=ENV, timeout=300)
    assert a.returncode == 0, a.stderr
    assert "Pareto front" in a.stdout and "parameter importances" in a.stdout
    assert (tmp_path / "results" / "studies" / "mo.png").stat().st_size > 1000


def test_diverged_trials_get_the_documented_value(tmp_path, monkeypatch):
    """return_values: a run that is not ok gets objective.failed; by default the worst value the study's ok trials
    scored, or +-FALLBACK before there is one (finite: the multi-objective TPE cannot take +-inf)."""
    from fpirhc.runs import tune

    obj = tune.Objective(["rms_error"], ["minimize"], [None], store=str(tmp_path))
    monkeypatch.setenv(tune.OBJECTIVE_ENV, obj.env())
    outs = [{"num": 0, "status": "diverged", "run_id": "x"}, {"num": 1, "status": "failed", "run_id": None},
            {"num": 2, "status": "lost"}]
    assert tune.return_values(outs) == [tune.FALLBACK] * 3
    obj = tune.Objective(["fidelity_score", "rms_error"], ["maximize", "minimize"], [-1.0, None], store=str(tmp_path))
    monkeypatch.setenv(tune.OBJECTIVE_ENV, obj.env())
    assert tune.return_values(outs[:1]) == [[-1.0, tune.FALLBACK]]
    (tmp_path / "studies").mkdir()
    storage = study_storage(tmp_path, "w")
    study = optuna.create_study(study_name="w", storage=storage, directions=["maximize", "minimize"])
    for vals, attrs in (([0.5, 2.0], {"status": "ok"}), ([0.25, 1.0], {"status": "cached"}),
                        ([-7.0, 9.0], {"status": "diverged", "failed_value": True})):
        t = study.ask()
        for k, v in attrs.items():
            t.set_user_attr(k, v)
        study.tell(t, vals)
    obj = tune.Objective(["fidelity_score", "rms_error"], ["maximize", "minimize"], [None, None], store=str(tmp_path),
                         storage=storage, study="w")
    monkeypatch.setenv(tune.OBJECTIVE_ENV, obj.env())
    assert tune.return_values(outs[:1]) == [[pytest.approx(0.225), pytest.approx(2.2)]]  # the ok trials' worst, 10 % worse
    monkeypatch.delenv(tune.OBJECTIVE_ENV)
    assert tune.return_values(outs) == ["diverged", "failed", "lost"]  # a grid sweep: the statuses, as before


def test_a_diverging_multi_objective_search_goes_on(tmp_path):
    """Trials that diverge (fig7, gradient rule per DoF, horizons chained from the optimised points) get finite
    failed values, worse than every ok trial, off the Pareto front, and the multi-objective TPE sampler keeps
    going past its random start-up trials (it broke on +-inf)."""
    p = sweep(tmp_path, *SEARCH, "optimizer.rule=gradient", "optimizer.block=dof", "chain=choice(optimized,plant)",
              "optimizer.warm_start=choice(none,shift)", "tracking.integral_ref=choice(track,nominal)",
              "objective=[rms_error,max_abs_F]", "hydra.sweeper.n_trials=14", "hydra.sweeper.sampler.n_startup_trials=4",
              "hydra.sweeper.study_name=div", "scenario=fig7", "T=0.2", "optimizer.iterations=21")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    _, trials = trials_of(tmp_path / "results", "div")
    assert len([t for t in trials if t.state.name == "COMPLETE"]) == 14
    assert all(math.isfinite(v) for t in trials for v in t.values)
    bad = [t for t in trials if t.user_attrs.get("failed_value")]
    assert bad and all(t.user_attrs["status"] in ("diverged", "cached", "locked") for t in bad), \
        [(t.params, t.user_attrs) for t in trials]
    ok = [t for t in trials if not t.user_attrs.get("failed_value")]
    assert ok and all(t.values[i] > max(o.values[i] for o in ok) for t in bad for i in (0, 1))  # worse than any ok
    front = {t.number for t in load_study(study_storage(tmp_path / "results", "div"), "div").best_trials}
    assert front and not front & {t.number for t in bad}


@pytest.mark.parametrize("launcher", [["hydra/launcher=serial"],
                                      ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5"]],
                         ids=["serial", "submitit_local"])
def test_a_search_under_hydras_own_launchers_tells_each_trials_stored_metric(tmp_path, launcher):
    """The search through the Hydra task (run_job) instead of the pool launcher: each trial's value is the
    rms_error its runs row holds."""
    if "submitit" in launcher[0]:
        pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    args = ["hydra/sweeper=optuna", "hydra.sweeper.n_jobs=2", "hydra.sweeper.sampler.seed=3", *launcher,
            "cost.A_c=tag(log, interval(0.0005, 0.005))", "hydra.sweeper.study_name=own", "hydra.sweeper.n_trials=2",
            *QUICK]
    p = sweep(tmp_path, *args)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    _, trials = trials_of(tmp_path / "results", "own")
    runs = stored(tmp_path / "results")
    assert len(trials) == 2 and len(runs) == 2
    for t in trials:
        rid = t.user_attrs.get("run_id")
        assert rid in runs.index and t.values == [pytest.approx(float(runs.loc[rid, "rms_error"]), rel=1e-12)]

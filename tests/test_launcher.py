"""The default (pool) launcher in-process: job semantics, no composition in the launcher, logs, progress.

The end-to-end cases through ``python -m fpirhc.sweep`` (parallel jobs, cached rerun and force, a failing job,
duplicate configs, bad input, dask, chunked submitit) are in tests/test_sweep.py, which runs the default launcher.
"""
from __future__ import annotations

import io
import os
import re
from pathlib import Path

import pytest

from fpirhc.runs import launcher as L
from fpirhc.runs import store as st
from fpirhc.runs.jobs import JobSpec
from fpirhc.runs.progress import SweepBar, format_seconds
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.sweep import main

QUICK = ["scenario=fig9", "T=0.1", "optimizer.iterations=1"]


# the jobs run the compiled kernels, loaded once in this process before any pool forks (tests/conftest.py); an
# FPIRHC_NUMBA=0 set here had no effect (fpirhc.method reads it at import, at collection)
pytestmark = pytest.mark.usefixtures("kernels")


def spec(num, store, horizon, **kw):
    cfg = scenario_config("fig9", T=0.05, horizon=horizon, **{"optimizer.iterations": 1})
    return JobSpec(num, [f"+horizon={horizon}"], cfg, st.run_id(cfg), str(store), **kw)


def test_cached_stale_force_and_failure_semantics(tmp_path, capsys):
    store = st.Store(tmp_path)
    specs = [spec(0, tmp_path, 6), spec(1, tmp_path, 10)]
    out = L.run_specs(specs, n_jobs=1)
    assert [out[i]["status"] for i in (0, 1)] == ["ok", "ok"]
    assert sorted(store.runs().horizon) == [6, 10] and set(store.runs().pid) == {os.getpid()}
    files = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*.parquet")}
    out = L.run_specs(specs, n_jobs=2)  # every job cached: nothing starts, nothing is written
    assert [out[i]["status"] for i in (0, 1)] == ["cached", "cached"]
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*.parquet")} == files
    assert capsys.readouterr().out.count("already has a complete ok result") == 2
    # computed by other simulation code: recomputed, says stale
    rid = specs[0].run_id
    row = store.run_row(rid)
    store.write(rid, {**row, "code": "0" * 16}, store.steps(run_ids=[rid]).drop(columns="run_id"),
                store.horizons(run_ids=[rid]).drop(columns="run_id"))
    out = L.run_specs(specs, n_jobs=1)
    assert (out[0]["status"], out[1]["status"]) == ("ok", "cached")
    assert "stale" in capsys.readouterr().out and store.run_row(rid)["code"] == st.code_fingerprint()
    # force recomputes; a forced failure over a stored result keeps that result (the failure is reported with
    # its traceback) and the other job still lands; a failure of a run with no result is recorded in the store
    failing = [spec(0, tmp_path, 6, force=True, fail_at_horizon=6), spec(1, tmp_path, 10, force=True)]
    out = L.run_specs(failing, n_jobs=1)
    assert (out[0]["status"], out[1]["status"]) == ("failed", "ok") and "forced failure" in out[0]["traceback"]
    said = capsys.readouterr().out
    assert f"the stored result of run {rid} is kept" in said and "RuntimeError: forced failure" in said
    rows = store.runs().set_index("horizon")
    assert rows.loc[6, "status"] == "ok" and store.is_complete(rid)
    out = L.run_specs([spec(2, tmp_path, 8, fail_at_horizon=8)], n_jobs=1)
    rows = store.runs().set_index("horizon")
    assert out[2]["status"] == "failed" and rows.loc[8, "status"] == "failed"
    assert "forced failure" in rows.loc[8, "traceback"]


def test_a_run_locked_by_a_live_job_is_skipped_not_failed(tmp_path, capsys):
    s = spec(0, tmp_path, 6)
    with st.Store(tmp_path).lock(s.run_id):
        out = L.run_specs([s], n_jobs=1)
    assert out[0]["status"] == "locked" and "being computed by pid" in out[0]["error"]
    assert st.read_runs(tmp_path).empty and "skipped" in capsys.readouterr().out


@pytest.mark.parametrize("backend", ["fork", "loky"])
def test_pool_runs_jobs_in_two_worker_processes(tmp_path, backend):
    specs = [spec(i, tmp_path, h) for i, h in enumerate((6, 8, 10, 12))]
    out = L.run_specs(specs, n_jobs=2, backend=backend)
    L.shutdown()
    assert sorted(out) == [0, 1, 2, 3] and {o["status"] for o in out.values()} == {"ok"}
    pids = {o["pid"] for o in out.values()}
    assert os.getpid() not in pids and len(pids) == 2
    assert set(st.read_runs(tmp_path).pid) == pids


def _blas_threads(chunk):
    from threadpoolctl import threadpool_info

    t = max((i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"), default=1)
    return [{"num": c, "pid": os.getpid(), "threads": t} for c in chunk]


def test_fork_workers_run_blas_on_one_thread_and_the_driver_keeps_its_own():
    from threadpoolctl import threadpool_info

    from fpirhc.runs import pool

    before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    got = [o for _, outs in pool._fork_results(iter([[0], [1], [2], [3]]), 2, _blas_threads, pool.Chunker(2))
           for o in outs]
    L.shutdown()
    assert {o["pid"] for o in got} - {os.getpid()} and {o["threads"] for o in got} == {1}
    assert [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"] == before


def _die_once_then_blas(chunk):
    mark = os.environ["FPIRHC_TEST_DIE_MARK"]
    if chunk[0].num == 0 and not os.path.exists(mark):
        open(mark, "w").close()
        os._exit(3)
    return [{**o, "num": c.num} for c, o in zip(chunk, _blas_threads([c.num for c in chunk]))]


def test_a_replacement_pools_workers_run_blas_on_one_thread_too(tmp_path, monkeypatch):
    """The BLAS limit is taken around a pool's first submit only (when it forks): a pool made after a worker died
    forks its own workers, and they too start with one BLAS thread while the driver keeps its own."""
    from threadpoolctl import threadpool_info

    from fpirhc.runs import pool

    L.shutdown()
    monkeypatch.setenv("FPIRHC_TEST_DIE_MARK", str(tmp_path / "died"))
    before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    first = pool.fork_pool(2)
    from types import SimpleNamespace

    chunks = iter([[SimpleNamespace(num=k)] for k in range(4)])
    got = [o for _, outs in pool._fork_results(chunks, 2, _die_once_then_blas, pool.Chunker(2)) for o in (outs or [])]
    replaced = pool.fork_pool(2)
    L.shutdown()
    assert (tmp_path / "died").exists() and replaced is not first  # a worker died and the pool was made again
    assert sorted(o["num"] for o in got) == [0, 1, 2, 3] and {o["threads"] for o in got} == {1}
    assert [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"] == before


def test_a_worker_that_always_dies_loses_its_jobs_not_the_sweep(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("fpirhc.runs.jobs.run_chunk_in_worker", _die)
    specs = [spec(0, tmp_path, 6), spec(1, tmp_path, 8)]
    out = L.run_specs(specs, n_jobs=2, backend="fork")
    c = capsys.readouterr()
    assert out == {} and "a worker died twice running jobs 0" in c.out + c.err, c.out + c.err
    monkeypatch.undo()
    out = L.run_specs(specs, n_jobs=2, backend="fork")  # the next sweep in this process gets a new pool
    L.shutdown()
    assert {o["status"] for o in out.values()} == {"ok"} and len(out) == 2


def test_a_worker_killed_once_is_replaced_and_only_its_jobs_are_run_again(tmp_path, monkeypatch, capsys):
    """A worker dies (SIGKILL, the OOM killer) in the middle of job 1: the pool is replaced, job 1 (and what
    was in flight with it) runs once more, every job ends ok and is stored once."""
    marker = tmp_path / "died"
    import functools

    monkeypatch.setattr("fpirhc.runs.jobs.run_chunk_in_worker", functools.partial(_die_once, marker=marker))
    specs = [spec(i, tmp_path / "s", h) for i, h in enumerate((6, 8, 10, 12))]
    out = L.run_specs(specs, n_jobs=2, backend="fork")
    L.shutdown()
    assert marker.exists() and sorted(out) == [0, 1, 2, 3], out
    assert {o["status"] for o in out.values()} <= {"ok", "cached"} and out[1]["status"] == "ok"
    runs = st.read_runs(tmp_path / "s")
    assert sorted(runs.horizon) == [6, 8, 10, 12] and set(runs.status) == {"ok"}


def _die(_):
    os._exit(3)


def _die_once(chunk, marker):
    from fpirhc.runs.jobs import execute_chunk, job_logging

    if any(s.num == 1 for s in chunk) and not marker.exists():
        marker.write_text("x")
        os.kill(os.getpid(), 9)
    with job_logging(chunk[0].log_file):
        return execute_chunk(chunk)


def test_longest_known_job_is_dispatched_first(tmp_path):
    store = st.Store(tmp_path)
    specs = [spec(0, tmp_path, 6), spec(1, tmp_path, 8), spec(2, tmp_path, 10)]
    L.run_specs(specs, n_jobs=1)
    for s, seconds in zip(specs, (1.0, 30.0, 5.0)):  # pretend earlier walls; then recompute all (force)
        row = store.run_row(s.run_id)
        store.write(s.run_id, {**row, "finished": row["started"] + __import__("pandas").Timedelta(seconds=seconds)},
                    store.steps(run_ids=[s.run_id]).drop(columns="run_id"),
                    store.horizons(run_ids=[s.run_id]).drop(columns="run_id"))
    for s in specs:
        s.force = True
    L.run_specs(specs, n_jobs=1)
    started = st.read_runs(tmp_path).sort_values("started").horizon.tolist()
    assert started == [8, 10, 6]


def test_main_hands_prepared_configs_to_the_launcher_which_composes_nothing(tmp_path, monkeypatch, capsys):
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    calls = []
    real = ConfigLoaderImpl.load_sweep_config
    monkeypatch.setattr(ConfigLoaderImpl, "load_sweep_config",
                        lambda self, *a, **k: calls.append(a) or real(self, *a, **k))
    monkeypatch.chdir(tmp_path)
    args = ["+horizon=6,10,20", *QUICK, "store=s", "hydra.launcher.backend=threading", "hydra.sweep.dir=m"]
    assert main(args) == 0
    assert calls == []  # no job composed again (Hydra's joblib launcher composes each one in its worker)
    runs = st.read_runs(tmp_path / "s")
    assert sorted(runs.horizon) == [6, 10, 20] and set(runs.status) == {"ok"}
    assert not list((tmp_path / "m").rglob(".hydra"))
    for num, h in enumerate((6, 10, 20)):  # each job's log holds its own messages only (threads share a logger)
        log = (tmp_path / "m" / str(num) / "job.log").read_text()
        assert f"job {num} start    +horizon={h}" in log and f"job {num} ok       +horizon={h}" in log
        assert len(re.findall(r"job \d+ start", log)) == 1
    err = capsys.readouterr().err
    assert "3/3 jobs" in err and "ETA" in err
    # the same jobs again: all cached, found by the launching process without starting a worker
    assert main(args) == 0
    assert "ok 0 / cached 3" in capsys.readouterr().out


def test_a_job_not_handed_over_is_composed_once_by_the_launcher(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    real = L.prepared
    monkeypatch.setattr(L, "prepared", lambda specs: real({}))  # as if another Hydra app used the launcher
    assert main(["+horizon=6,10", *QUICK, "store=a", "hydra.launcher.backend=threading"]) == 0
    monkeypatch.setattr(L, "prepared", real)
    assert main(["+horizon=6,10", *QUICK, "store=b", "hydra/launcher=serial"]) == 0
    a, b = st.read_runs(tmp_path / "a"), st.read_runs(tmp_path / "b")
    assert a.run_id.tolist() == b.run_id.tolist() and a.rms_error.tolist() == b.rms_error.tolist()
    assert a.overrides.tolist() == b.overrides.tolist()


def test_sweep_bar_counts_elapsed_and_eta():
    buf = io.StringIO()
    bar = SweepBar(6, "[x] sweep", done=2, stream=buf)
    bar.update("ok")
    bar.update("failed")
    bar.close()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("[x] sweep [") and "2/6 jobs" in lines[0] and lines[0].endswith("ETA ?")
    assert "4/6 jobs (1 failed)" in lines[-1] and re.search(r"elapsed 0:\d\d ETA 0:\d\d$", lines[-1])
    assert format_seconds(3725) == "1:02:05" and format_seconds(None) == "?"


def test_backend_dask_without_distributed_is_bad_input(monkeypatch):
    import importlib.util

    from fpirhc.runs.prepare import SweepError, prepare
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    with pytest.raises(SweepError, match=r"pip install 'fpirhc\[dask\]'"):
        prepare(["hydra.launcher.backend=dask"])


def test_job_messages_reach_the_stdout_of_the_moment_even_under_a_leftover_block(capsys):
    """A block outlives a redirect of stdout (a long sweep, a test's capture): its messages follow sys.stdout;
    and a block whose handlers were removed from outside does not swallow the next block's messages."""
    import contextlib
    import logging

    from fpirhc.runs import jobs

    outer = jobs.job_logging()
    outer.__enter__()
    try:
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), jobs.job_logging():
            jobs.LOGGER.info("to the redirected stdout")
        assert "[fpirhc.sweep] to the redirected stdout" in buf.getvalue()
        assert "redirected" not in capsys.readouterr().out
        saved = list(jobs.LOGGER.handlers)
        for h in saved:  # as if something reset the logger's handlers under the open block
            jobs.LOGGER.removeHandler(h)
        with jobs.job_logging():
            jobs.LOGGER.info("after the reset")
        assert "after the reset" in capsys.readouterr().out
        for h in saved:
            jobs.LOGGER.addHandler(h)
    finally:
        outer.__exit__(None, None, None)
    assert not jobs.LOGGER.handlers and jobs.LOGGER.propagate and logging.getLogger("fpirhc.sweep") is jobs.LOGGER


def test_the_pool_launcher_refuses_another_apps_task_at_setup():
    """The pool launcher runs fpirhc's prepared jobs, never the task it is given: selected by another Hydra app it
    would turn that app's jobs into fpirhc simulations, so it refuses the task in one line before any job."""
    from omegaconf import OmegaConf

    from fpirhc.runs.task import run_job
    from hydra_plugins.fpirhc_launcher.pool_launcher import PoolLauncher

    def my_app(cfg):
        return cfg

    with pytest.raises(ValueError, match=r"runs python -m fpirhc.sweep's own jobs, not the task .*my_app;") as e:
        PoolLauncher(n_jobs=2).setup(hydra_context=None, task_function=my_app, config=OmegaConf.create())
    assert "\n" not in str(e.value)
    from fpirhc.runs.tune import trial_task

    for task in (run_job, trial_task):  # the sweep's own tasks (a grid, a search)
        launcher = PoolLauncher(n_jobs=2)
        launcher.setup(hydra_context=None, task_function=task, config=OmegaConf.create({"a": 1}))
        assert launcher.task_function is task and launcher.config.a == 1


def _slow_job_1(original, spec):
    from fpirhc.runs import jobs

    if spec.num == 1:  # a runaway: it notes itself as started, then never ends by itself
        jobs._mark(spec.num)
        import time
        time.sleep(600)
    return original(spec)


def _kills_its_worker(original, spec):
    if spec.num == 1:
        from fpirhc.runs import jobs

        jobs._mark(spec.num)
        os._exit(3)
    return original(spec)


def test_a_job_past_job_timeout_is_killed_stored_failed_and_the_others_finish(tmp_path, monkeypatch, capsys):
    """``hydra.launcher.job_timeout``: a job that runs past it has its worker killed; it is stored as failed with
    the reason, its lock released; the pool is replaced and every other job (those in its chunk too) ends ok."""
    import functools

    from fpirhc.runs import jobs

    monkeypatch.setattr(jobs, "_compute", functools.partial(_slow_job_1, jobs._compute))
    specs = [spec(i, tmp_path, h) for i, h in enumerate((6, 8, 10, 12))]
    out = L.run_specs(specs, n_jobs=2, backend="fork", job_timeout=3.0)
    L.shutdown()
    assert sorted(out) == [0, 1, 2, 3]
    assert out[1]["status"] == "failed" and "exceeded job_timeout=3 s" in out[1]["error"]
    assert {out[i]["status"] for i in (0, 2, 3)} == {"ok"}
    runs = st.read_runs(tmp_path).set_index("horizon")
    assert runs.loc[8, "status"] == "failed" and "exceeded job_timeout=3 s" in runs.loc[8, "error"]
    assert set(runs.loc[[6, 10, 12], "status"]) == {"ok"} and len(runs) == 4
    assert not list((tmp_path / "locks").glob("*.lock"))  # the killed worker's lock was taken over, released
    assert "exceeded job_timeout=3 s" in capsys.readouterr().out


def test_a_job_that_kills_its_worker_runs_once_more_alone_then_is_lost_and_the_rest_finish(tmp_path, monkeypatch,
                                                                                           capsys):
    """The job a dead worker was computing is run once more on its own; dying again it is lost (said); the jobs
    that were lost with it only as bystanders run again as they were and end ok."""
    import functools

    from fpirhc.runs import jobs

    monkeypatch.setattr(jobs, "_compute", functools.partial(_kills_its_worker, jobs._compute))
    specs = [spec(i, tmp_path, h) for i, h in enumerate((6, 8, 10, 12))]
    out = L.run_specs(specs, n_jobs=2, backend="fork")
    L.shutdown()
    said = capsys.readouterr()
    assert 1 not in out and "a worker died twice running jobs 1:" in said.out + said.err
    # a chunk-mate committed before the death is found complete when its chunk runs again: cached
    assert sorted(out) == [0, 2, 3] and {o["status"] for o in out.values()} <= {"ok", "cached"}
    assert sorted(st.read_runs(tmp_path).horizon) == [6, 10, 12]
    # the same with job 1 sharing its chunk with job 0 (the chunk was lost twice, job 0 with it)
    from fpirhc.runs import pool
    from fpirhc.runs.jobs import run_chunk_in_worker

    specs = [spec(i, tmp_path / "b", h) for i, h in enumerate((6, 8, 10, 12))]
    got = list(pool._fork_results(iter([specs[:2], specs[2:]]), 2, run_chunk_in_worker, pool.Chunker(2)))
    L.shutdown()
    done = {o["num"]: o["status"] for _, outs in got if outs for o in outs}
    assert sorted(done) == [0, 2, 3] and set(done.values()) <= {"ok", "cached"}
    assert [c[0].num for c, outs in got if outs is None] == [1]
    assert sorted(st.read_runs(tmp_path / "b").horizon) == [6, 10, 12]


def test_job_messages_print_after_the_logger_was_used_outside_a_block(capsys):
    """The CI failure of two launcher tests: a job run outside any logging block (a test calling ``execute``)
    asked the logger whether INFO was enabled while the root's level said no, and the logger cached that answer;
    a block then set the level by assignment, which keeps the cache, and every INFO message of the next tests was
    dropped. The block sets it with ``setLevel``, which clears the cache."""
    import logging

    from fpirhc.runs import joblog

    logging.getLogger().setLevel(logging.WARNING)
    joblog.LOGGER.info("outside any block: dropped, and cached as disabled")
    assert not joblog.LOGGER.isEnabledFor(logging.INFO)
    with joblog.job_logging():
        joblog.LOGGER.info("inside the block")
    assert "[fpirhc.sweep] inside the block" in capsys.readouterr().out
    assert not joblog.LOGGER.isEnabledFor(logging.INFO)  # restored with the level (the cache cleared again)

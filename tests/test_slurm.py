"""The Slurm path (``hydra/launcher=slurm``: submitit's Slurm executor and fpirhc's chunked launcher) against a
real Slurm, through the real command line.

``make test-slurm`` starts a single-node Slurm on 127.0.0.1 with ``scripts/slurm-local.sh`` (slurmctld, slurmd,
slurmdbd with MariaDB: submitit reads job states with ``sacct``), runs this file and stops it. Without a
reachable Slurm (no ``sinfo``, or ``sinfo`` fails) every test is skipped with the reason, before anything
starts: ``make test`` stays green and pays nothing (``FPIRHC_REQUIRE_SLURM=1``, as ``make test-slurm`` sets it,
makes that a failure). ``SLURM_CONF`` is honoured; unset, the script's own config
(``$FPIRHC_SLURM_DIR/etc/slurm.conf``) is used if it exists.

The jobs run compiled kernels (the real path; ``FPIRHC_NUMBA`` is not set to 0): the module first compiles or
loads them once (:func:`fpirhc.method.warmup.warm_up`, minutes on a cold machine, about a second warm), so every
Slurm job loads numba's on-disk cache, which is what the last test checks.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fpirhc.runs import store as st

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
SCRIPT_CONF = Path(os.environ.get("FPIRHC_SLURM_DIR", "/var/tmp/fpirhc-slurm")) / "etc" / "slurm.conf"
QUICK = ["scenario=fig9", "T=0.2"]
SLURM = ["hydra/launcher=slurm", "hydra.launcher.timeout_min=10", "hydra.launcher.mem_gb=1"]


def _env() -> dict:
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
    env.pop(st.STORE_ENV, None)
    env.pop("FPIRHC_NUMBA", None)
    if not env.get("SLURM_CONF") and not Path("/etc/slurm/slurm.conf").is_file() and SCRIPT_CONF.is_file():
        env["SLURM_CONF"] = str(SCRIPT_CONF)
    return env


ENV = _env()


def _controller():
    """``(address, port)`` of the first SlurmctldHost of the slurm.conf in use, if it says so plainly (else None)."""
    conf = Path(ENV.get("SLURM_CONF") or "/etc/slurm/slurm.conf")
    try:
        text = conf.read_text()
    except OSError:
        return None
    host = re.search(r"^\s*SlurmctldHost\s*=\s*([^\s(#]+)(?:\(([^)\s]+)\))?", text, re.M | re.I)
    port = re.search(r"^\s*SlurmctldPort\s*=\s*(\d+)\s*$", text, re.M | re.I)
    if host is None:
        return None
    return host.group(2) or host.group(1), int(port.group(1)) if port else 6817


def _slurm_missing() -> str | None:
    """Why no Slurm is reachable here (None: ``sinfo`` answers)."""
    if shutil.which("sinfo") is None:
        return "no Slurm here (no sinfo; make test-slurm starts a local one)"
    if not ENV.get("SLURM_CONF") and not Path("/etc/slurm/slurm.conf").is_file():
        return "no Slurm configured (no SLURM_CONF, /etc/slurm/slurm.conf or scripts/slurm-local.sh config)"
    ctld = _controller()
    if ctld is not None:  # sinfo retries a controller that is down for ~10 s: a connect tells at once
        import socket

        try:
            socket.create_connection(ctld, timeout=3).close()
        except OSError as e:
            return f"no slurmctld at {ctld[0]}:{ctld[1]} ({type(e).__name__}: {e})"
    try:
        p = subprocess.run(["sinfo", "-h", "-o", "%a %t"], env=ENV, capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "sinfo did not answer in 30 s"
    if p.returncode != 0:
        return f"sinfo fails (exit {p.returncode}): {' '.join(p.stderr.split())[:200]}"
    if not re.search(r"^up (idle|mix|alloc)", p.stdout, re.M):
        return f"no Slurm node is up: {' '.join(p.stdout.split())[:200]}"
    return None


@pytest.fixture(scope="module")
def slurm():
    """A reachable Slurm with the kernels compiled on this machine, else the whole module skipped."""
    why = _slurm_missing()
    if why and os.environ.get("FPIRHC_REQUIRE_SLURM") == "1":  # make test-slurm: a Slurm was started for these
        pytest.fail(f"FPIRHC_REQUIRE_SLURM=1 but {why}")
    if why:
        pytest.skip(why)
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    warm = subprocess.run([sys.executable, "-c", "from fpirhc.method.warmup import warm_up; print(warm_up())"],
                          env=ENV, capture_output=True, text=True, timeout=1200)
    assert warm.returncode == 0, warm.stderr[-2000:]
    return ENV


def sweep(cwd, *args, env, timeout=600):
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=cwd, capture_output=True, text=True,
                       env=env, timeout=timeout)
    p.wall = time.time() - t0
    return p


def sweep_dir(cwd: Path, out: str) -> Path:
    return cwd / re.search(r"Hydra logs (\S+)", out).group(1)


def slurm_jobs(sdir: Path) -> list:
    """The Slurm jobs of a sweep: its array tasks ``<job>_<task>``, or ``<job>`` for a sweep of one job (submitit's
    folders ``<sweep dir>/.submitit/<id>``; an array's own ``<job>`` folder holds only its submission)."""
    names = [p.name for p in (sdir / ".submitit").iterdir() if p.is_dir() and re.fullmatch(r"\d+(_\d+)?", p.name)]
    arrays = {n.split("_")[0] for n in names if "_" in n}
    return sorted(n for n in names if n not in arrays)


def sacct(env, *ids) -> dict:
    """``{job id: (state, elapsed seconds)}`` of the given jobs (array tasks as ``<job>_<task>``), from sacct."""
    p = subprocess.run(["sacct", "-X", "-n", "-P", "-o", "JobID,State,ElapsedRaw", "-j", ",".join(ids)], env=env,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    rows = [line.split("|") for line in p.stdout.splitlines()]
    return {r[0]: (r[1].split()[0], int(r[2])) for r in rows if len(r) == 3}


def settled(env, ids, timeout=60.0) -> dict:
    """sacct's view once every job has left PENDING/RUNNING (slurmdbd lags the controller by a moment)."""
    deadline = time.time() + timeout
    while True:
        acc = sacct(env, *ids)
        if set(acc) >= set(ids) and all(s not in ("PENDING", "RUNNING", "COMPLETING") for s, _ in acc.values()) \
                or time.time() > deadline:
            return acc
        time.sleep(1.0)


def counts(out: str) -> str:
    return re.findall(r"\] (ok \d+ / cached \d+ / diverged \d+ / failed \d+.*)", out)[-1]


# ----------------------------------------------------------------------------------------------------- the tests
def test_a_multirun_on_slurm_stores_every_run_and_a_rerun_is_cached(slurm, tmp_path):
    store = tmp_path / "s"
    p = sweep(tmp_path, "+horizon=6,10,20", *QUICK, *SLURM, f"store={store}", env=slurm)
    assert p.returncode == 0, p.stdout + p.stderr
    assert counts(p.stdout).startswith("ok 3 / cached 0 / diverged 0 / failed 0"), p.stdout
    runs = st.read_runs(store)
    assert sorted(runs.horizon) == [6, 10, 20] and set(runs.status) == {"ok"}
    jobs = slurm_jobs(sweep_dir(tmp_path, p.stdout))
    assert len(jobs) == 3, jobs                  # one Slurm job each (chunk_size 1: submitit's own launcher)
    acc = settled(slurm, jobs)
    assert {s for s, _ in acc.values()} == {"COMPLETED"}, acc
    assert os.getpid() not in set(runs.pid) and len(set(runs.pid)) == 3  # computed by the Slurm jobs

    again = sweep(tmp_path, "+horizon=6,10,20", *QUICK, *SLURM, f"store={store}", env=slurm)
    assert again.returncode == 0, again.stdout + again.stderr
    assert counts(again.stdout).startswith("ok 0 / cached 3 / diverged 0 / failed 0"), again.stdout
    assert st.read_runs(store).run_id.tolist() == runs.run_id.tolist()


def test_chunk_size_2_packs_jobs_into_array_tasks_each_job_its_own_hydra_job_id(slurm, tmp_path):
    from omegaconf import OmegaConf

    store = tmp_path / "s"
    p = sweep(tmp_path, "+horizon=6,10,20", *QUICK, *SLURM, "hydra.launcher.chunk_size=2", f"store={store}",
              env=slurm)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    assert "3 jobs in 2 array tasks (chunk_size=2)" in out
    assert counts(p.stdout).startswith("ok 3 / cached 0 / diverged 0 / failed 0"), p.stdout
    sdir = sweep_dir(tmp_path, p.stdout)
    ids = [OmegaConf.load(sdir / str(n) / ".hydra" / "hydra.yaml").hydra.job.id for n in range(3)]
    assert len(set(ids)) == 3, ids                # unique per job, though jobs 0 and 1 share an array task
    tasks = [i.rsplit(".", 1)[0] for i in ids]
    assert tasks[0] == tasks[1] != tasks[2] and re.fullmatch(r"\d+_0", tasks[0]) and tasks[2].endswith("_1"), ids
    assert [i.rsplit(".", 1)[1] for i in ids] == ["0", "1", "0"]
    runs = st.read_runs(store).set_index("horizon")
    assert set(runs.status) == {"ok"} and runs.pid[6] == runs.pid[10] != runs.pid[20]
    acc = settled(slurm, tasks[::2])
    assert {s for s, _ in acc.values()} == {"COMPLETED"}, acc


def _sweep_then_scancel(args, tmp_path, slurm, target) -> tuple:
    """Start the sweep ``args``; poll ``target()`` (every 0.2 s, for at most 300 s) until it names the Slurm job
    to cancel, ``scancel`` it, wait for the driver: ``(process, its output, the job cancelled)``. The driver's
    process group and the job's array are stopped whatever happens."""
    p = subprocess.Popen(args, cwd=tmp_path, env=slurm, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    job = None
    try:
        deadline = time.time() + 300
        while job is None and time.time() < deadline and p.poll() is None:
            job = target()
            if job is None:
                time.sleep(0.2)
        assert job is not None, "nothing to cancel (the sweep ended, or 300 s passed)"
        c = subprocess.run(["scancel", job], env=slurm, capture_output=True, text=True, timeout=30)
        assert c.returncode == 0, c.stderr
        out, _ = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=30)
        if job is not None:
            subprocess.run(["scancel", job.split("_")[0]], env=slurm, capture_output=True, timeout=30)
    return p, out, job


def _task_0_running(tmp_path, slurm):
    """``<array>_0`` once Slurm runs array task 0 of the sweep in ``tmp_path`` (to be killed mid-job), else None."""
    ids = [f.name[:-2] for f in tmp_path.glob("multirun/*/*/.submitit/*_0") if re.fullmatch(r"\d+_0", f.name)]
    if not ids:
        return None
    q = subprocess.run(["squeue", "-h", "-r", "-o", "%i %t", "-j", ids[0]], env=slurm, capture_output=True,
                       text=True, timeout=30)
    return f"{ids[0]}_0" if f"{ids[0]}_0 R" in q.stdout.splitlines() else None


def test_scancel_of_one_array_task_loses_its_jobs_keeps_the_others_and_exits_1(slurm, tmp_path):
    """Task 0 (two long jobs) is cancelled as soon as it runs; task 1 (two jobs of a few seconds) runs on.
    The driver waits for task 1, stores its runs, reports task 0's jobs lost, and exits 1 (README: a job lost);
    the store holds exactly the runs the summary calls ok."""
    store = tmp_path / "s"
    args = [sys.executable, "-m", "fpirhc.sweep", "scenario=fig9", "T=60,3", "+horizon=6,10", *SLURM,
            "hydra.launcher.chunk_size=2", f"store={store}"]
    p, out, task = _sweep_then_scancel(args, tmp_path, slurm, lambda: _task_0_running(tmp_path, slurm))
    array = task.split("_")[0]
    assert p.returncode == 1, out
    assert re.search(rf"array task {array}_0 ended without results \(2 jobs\).*CANCELLED", out), out
    rows = {int(m[0]): m[1] for m in re.findall(r"^  (\d+)\s+(\w+)\s", out, re.M)}
    assert rows == {0: "lost", 1: "lost", 2: "ok", 3: "ok"}, out   # jobs: (T, horizon) = (60, 6), (60, 10), (3, 6), (3, 10)
    runs = st.read_runs(store)
    assert sorted(zip(runs['T'], runs.horizon, runs.status)) == [(3.0, 6, "ok"), (3.0, 10, "ok")]
    acc = settled(slurm, [f"{array}_0", f"{array}_1"])
    assert acc[f"{array}_0"][0] == "CANCELLED" and acc[f"{array}_1"][0] == "COMPLETED", acc


def test_a_slurm_job_loads_the_compiled_kernels_instead_of_compiling_them(slurm, tmp_path):
    """The job inherits the driver's environment (sbatch exports it), NUMBA_CACHE_DIR included: with the kernels
    compiled on this machine (the fixture), a job of a 0.2 s run loads every kernel from that cache and compiles
    none (numba's cache debug lines in the job's log: loaded from the driver's cache folder, nothing saved)."""
    from fpirhc.method._cache import CACHE_DIR

    if CACHE_DIR is None:
        pytest.skip("kernels not compiled (FPIRHC_NUMBA=0)")
    env = {**slurm, "NUMBA_DEBUG_CACHE": "1"}
    p = sweep(tmp_path, *QUICK, *SLURM, f"store={tmp_path / 's'}", env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert counts(p.stdout).startswith("ok 1 /"), p.stdout
    sdir = sweep_dir(tmp_path, p.stdout)
    (job,) = slurm_jobs(sdir)
    log = "".join(f.read_text() for f in (sdir / ".submitit" / job).glob("*_log.*"))
    loaded = [f.strip("'\"") for f in re.findall(r"\[cache\] data loaded from (\S+)", log)]
    saved = re.findall(r"\[cache\] data saved to (\S+)", log)
    assert loaded and not saved, (len(loaded), saved[:3], log[-3000:])
    assert all(Path(f).resolve().is_relative_to(Path(CACHE_DIR).resolve()) for f in loaded), loaded[:3]
    state, elapsed = settled(slurm, [job])[job]
    wall = st.read_runs(tmp_path / "s").wall_time.iloc[0]
    assert state == "COMPLETED"
    print(f"\nslurm job {job} of a T=0.2 fig9 run: {elapsed} s in Slurm (sacct), run wall {wall:.2f} s, "
          f"sweep {p.wall:.1f} s end to end; {len(loaded)} kernels loaded from the cache, 0 compiled; "
          f"load {os.getloadavg()[0]:.2f}")


def test_a_task_cancelled_after_committing_a_run_reports_that_run_as_the_store_holds_it(slurm, tmp_path):
    """A chunk commits what it has computed every few seconds (fpirhc.runs.jobs.COMMIT_SECONDS), but its jobs'
    outcome files are written when the whole chunk ends: a task killed between a commit and its end leaves runs
    in the store that the summary must not call lost. Job 0 (T=150: ~14 s on a quiet machine, longer than the
    commit interval, so the chunk commits it before job 1 starts) is committed, then the task is cancelled while
    job 1 (T=1500, ~2 min) computes: job 0 is reported ok as stored, job 1 lost, exit 1. (With T=40 for job 0 the
    test passed only on a loaded machine: on a quiet one job 0 took 3.8 s, under the 5 s commit interval, and
    the chunk committed both runs together at its end, before the cancel.)"""
    store = tmp_path / "s"
    args = [sys.executable, "-m", "fpirhc.sweep", "scenario=fig9", "T=150,1500", "optimizer.iterations=100",
            "record=summary", *SLURM, "hydra.launcher.chunk_size=2", f"store={store}"]
    def committed():  # the one task (submitted as a plain job) once its chunk has committed a batch
        if not list((store / "runs").glob("*.parquet")):
            return None
        (job,) = slurm_jobs(next(tmp_path.glob("multirun/*/*")))
        return job

    p, out, _ = _sweep_then_scancel(args, tmp_path, slurm, committed)
    runs = st.read_runs(store)
    assert runs['T'].tolist() == [150.0] and runs.status.tolist() == ["ok"], out
    rows = {int(m[0]): (m[1], m[2]) for m in re.findall(r"^  (\d+)\s+(\w+)\s+(\S+)", out, re.M)}
    assert rows == {0: ("ok", runs.run_id[0]), 1: ("lost", "-")}, out
    assert p.returncode == 1, out


def test_scancel_of_one_job_without_chunks_waits_for_the_others(slurm, tmp_path):
    """The same with ``chunk_size=1`` (Hydra's own submitit launcher: one array task per job): job 0 (long) is
    cancelled as soon as it runs, job 1 (~20 s) runs on and is stored; the summary says so, exit 1."""
    store = tmp_path / "s"
    args = [sys.executable, "-m", "fpirhc.sweep", "scenario=fig9", "T=400,150", "optimizer.iterations=100",
            "record=summary", *SLURM, f"store={store}"]
    p, out, _ = _sweep_then_scancel(args, tmp_path, slurm, lambda: _task_0_running(tmp_path, slurm))
    runs = st.read_runs(store)
    assert runs['T'].tolist() == [150.0] and runs.status.tolist() == ["ok"], out
    rows = {int(m[0]): m[1] for m in re.findall(r"^  (\d+)\s+(\w+)\s", out, re.M)}
    assert rows == {0: "lost", 1: "ok"}, out
    assert p.returncode == 1, out


def test_a_dead_tasks_job_whose_run_was_committed_gets_its_outcome_file(tmp_path):
    """No Slurm needed: ``_gather``'s contract for a task that ended without results. The job ``stored`` finds
    in the store gets a COMPLETED return and its outcome file (what the driver's summary reads); the job it does
    not find stays FAILED with no outcome file (the summary: lost); a job whose own outcome file exists is not
    looked up (its file is what the task wrote)."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    import json

    from hydra.core.utils import JobStatus
    from hydra_plugins.fpirhc_launcher.chunked_submitit import _gather

    from fpirhc.runs.task import OUTCOME_FILE, write_outcome

    class Dead:
        job_id = "9_0"

        def results(self):
            raise RuntimeError("Job 9_0 has not produced any output (state: CANCELLED)")

    chunk = [(["T=1"], "k", 0, "j0", {}), (["T=2"], "k", 1, "j1", {}), (["T=3"], "k", 2, "j2", {})]
    write_outcome(tmp_path / "2", {"num": 2, "status": "ok", "run_id": "c"})
    asked = []

    def stored(p, why):
        asked.append(p[2])
        return {"num": p[2], "status": "ok", "run_id": "a", "error": f"{why} ended"} if p[2] == 0 else None

    out = _gather([Dead()], [chunk], tmp_path, stored=stored)
    assert asked == [0, 1]
    assert [r.status for r in out] == [JobStatus.COMPLETED, JobStatus.FAILED, JobStatus.FAILED]
    assert out[0].return_value == "ok" and "CANCELLED" in str(out[1]._return_value)
    assert json.loads((tmp_path / "0" / OUTCOME_FILE).read_text())["error"] == "array task 9_0 ended"
    assert not (tmp_path / "1" / OUTCOME_FILE).exists()
    assert json.loads((tmp_path / "2" / OUTCOME_FILE).read_text())["run_id"] == "c"

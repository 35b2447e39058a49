"""Sweep scaling: six jobs of about the same length, 1 against 2 workers, through joblib and the CLI."""
from __future__ import annotations

import importlib.util

import os

import subprocess
import sys
import tempfile
import time
import warnings
from statistics import median

import numpy as np

from ..runs.simulate import simulate_config

from ..runs.scenarios import scenario_config

from .common import SWEEP_MAX_T, SWEEP_PARAM, SWEEP_VALUES, _log, _med

def _sweep_job(T: float, value: float) -> dict:
    """One job of the joblib sweep (module level so loky workers can import it)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0, c0 = time.perf_counter(), time.process_time()
        res = simulate_config(scenario_config("fig9", T=T, **{SWEEP_PARAM: value}))
        return dict(status=res.status.value, wall=time.perf_counter() - t0, cpu=time.process_time() - c0,
                    pid=os.getpid())


def _sweep_joblib(T, n_jobs, fresh=True):
    """Wall time of the 6 jobs through joblib; ``fresh`` shuts the reusable loky pool down first, so the
    time includes starting the workers (and their imports), as a new sweep does."""
    from joblib import Parallel, delayed
    if fresh and n_jobs > 1:
        try:
            from joblib.externals.loky import get_reusable_executor
            get_reusable_executor().shutdown(wait=True)
        except Exception:  # noqa: BLE001 - best effort; then the pool may be warm
            pass
    t0 = time.perf_counter()
    jobs = Parallel(n_jobs=n_jobs)(delayed(_sweep_job)(T, v) for v in SWEEP_VALUES)
    return time.perf_counter() - t0, jobs


def _sweep_cli(T, n_jobs, rerun=False):
    """Wall of ``python -m fpirhc.sweep`` over the 6 jobs in a fresh store; with ``rerun`` the same command
    is run again on that store (every job cached), whose wall is the runner's fixed cost (``rerun_wall``)."""
    with tempfile.TemporaryDirectory(prefix="fpirhc-bench-") as tmp:
        cmd = [sys.executable, "-m", "fpirhc.sweep", "scenario=fig9", f"T={T}",
               f"{SWEEP_PARAM}=" + ",".join(repr(v) for v in SWEEP_VALUES),
               f"store={os.path.join(tmp, 'store')}", f"hydra.launcher.n_jobs={n_jobs}",
               f"hydra.sweep.dir={os.path.join(tmp, 'multirun')}", f"hydra.run.dir={os.path.join(tmp, 'run')}"]
        import resource
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=1800)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        if out.returncode != 0:
            raise RuntimeError(f"fpirhc.sweep exited {out.returncode}: {out.stderr.strip()[-500:]}")
        rerun_wall = None
        if rerun:
            t1 = time.perf_counter()
            subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=1800, check=True)
            rerun_wall = time.perf_counter() - t1
        n_ok = None
        try:
            from ..runs.store import read_runs
            runs = read_runs(os.path.join(tmp, "store"))
            n_ok = int(len(runs))
        except Exception:  # noqa: BLE001 - the count is informational
            pass
    # cpu: the sweep process and every descendant it waited for (Hydra, loky workers), start-up included
    return wall, dict(command=" ".join(cmd[1:]), runs=n_ok, cpu=cpu, cpu_per_wall=cpu / wall, rerun_wall=rerun_wall)


def bench_sweep(job_seconds, repeats, prefer_cli=True, T=None):
    """6-job sweep with n_jobs = 1 and 2; T calibrated so one job takes about ``job_seconds`` (or given)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_cal = 0.1 if job_seconds is not None and job_seconds < 1.0 else 1.0  # --quick: tiny jobs
        simulate_config(scenario_config("fig9", T=0.02))  # warm: kernels loaded, caches filled
        t0 = time.perf_counter()
        simulate_config(scenario_config("fig9", T=t_cal))
        per_s = (time.perf_counter() - t0) / t_cal
    if T is None:
        T = float(min(SWEEP_MAX_T, max(0.05, round(job_seconds / per_s, 2))))
    method, note = "joblib", ""
    if prefer_cli == "joblib":
        prefer_cli = False
        note = "joblib.Parallel over fpirhc.simulate (the runner's own overhead excluded)"
    elif prefer_cli and importlib.util.find_spec("fpirhc.sweep") is not None:
        try:
            _log("sweep: probing python -m fpirhc.sweep (T=0.02, n_jobs=2)")
            _sweep_cli(0.02, 2)
            method = "fpirhc.sweep"
        except Exception as exc:  # noqa: BLE001 - fall back, and say why
            note = f"fpirhc.sweep failed, used joblib: {exc}"[:600]
    elif prefer_cli:
        note = "fpirhc.sweep not importable; joblib.Parallel over fpirhc.simulate"
    elif not note:
        note = "joblib.Parallel over fpirhc.simulate (chosen: --quick or --sweep-joblib)"
    walls = {1: [], 2: []}
    warm = []
    fixed = {}
    details, cpw = {}, {}
    for n_jobs in (1, 2):
        for r in range(max(1, repeats)):
            _log(f"sweep n_jobs={n_jobs} repeat {r + 1}/{repeats} ({method}, T={T})")
            if method == "fpirhc.sweep":
                w, det = _sweep_cli(T, n_jobs, rerun=(r == 0))
                if det.get("rerun_wall") is not None:
                    fixed[n_jobs] = det["rerun_wall"]
            else:
                w, jobs = _sweep_joblib(T, n_jobs, fresh=True)
                det = dict(job_walls=[j["wall"] for j in jobs], job_cpu=[j["cpu"] for j in jobs],
                           statuses=[j["status"] for j in jobs], workers=len({j["pid"] for j in jobs}),
                           # CPU seconds the jobs got per wall second of the sweep: about n_jobs on an idle
                           # machine; about 1 or less for n_jobs = 2 means no free second core (shared box)
                           cpu_per_wall=sum(j["cpu"] for j in jobs) / w)
                if n_jobs > 1:  # the same sweep again on the now-running pool
                    warm.append(_sweep_joblib(T, n_jobs, fresh=False)[0])
            walls[n_jobs].append(w)
            cpw.setdefault(n_jobs, []).append(det.get("cpu_per_wall"))
            details[n_jobs] = det
    w1, w2 = median(walls[1]), median(walls[2])
    res = dict(method=method, note=note, jobs=len(SWEEP_VALUES), param=SWEEP_PARAM, values=list(SWEEP_VALUES),
               T=T, wall_1=w1, wall_2=w2, walls_1=walls[1], walls_2=walls[2], speedup=w1 / w2,
               cpu_per_wall_1=_med(cpw.get(1, [])), cpu_per_wall_2=_med(cpw.get(2, [])),
               job_seconds_estimate=per_s * T, fixed_1=fixed.get(1), fixed_2=fixed.get(2),
               # measured compute per job: (sweep wall - its cached-rerun wall) / jobs for the CLI, the
               # jobs' own median wall for joblib (both at n_jobs = 1)
               job_seconds=((w1 - fixed[1]) / len(SWEEP_VALUES) if fixed.get(1) is not None else
                            (median(details[1]["job_walls"]) if "job_walls" in details.get(1, {}) else None)),
               details={str(k): v for k, v in details.items()})
    if warm:  # joblib only: wall with the workers already started (not what a new sweep costs)
        res.update(wall_2_warm=median(warm), walls_2_warm=warm, speedup_warm=w1 / median(warm))
    return res


# ---------------------------------------------------------------------------------------------------------
# the whole run
# ---------------------------------------------------------------------------------------------------------

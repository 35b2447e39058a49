"""Sweep section extras: the six-job main job through ``python -m fpirhc.sweep`` with 1 and 2 workers.

The main job (``+horizon=6,10,20 optimizer=transpose,shooting``, fig9 at its preset T = 6 s) has jobs of
unequal length, so two workers cannot halve it: its ideal speed-up is ``min(2, total / longest)`` with
the per-job compute times taken from the runs table of the one-worker sweep (``finished - started``).
Reported: the end-to-end wall speed-up (process start, Hydra, pool and all; what a user waits for), the
same over the jobs' own span (first start to last finish), and ``efficiency = measured / ideal``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from statistics import median

__all__ = ["MAIN_JOB", "bench_main_job", "ideal_speedup", "TARGETS", "verdicts", "rows"]

MAIN_JOB = ("+horizon=6,10,20", "optimizer=transpose,shooting", "scenario=fig9", "T=6")
TARGETS = {
    "sweep_speedup_issue12": "6 calibrated jobs: speed-up at least 1.85x from 1 to 2 jobs (issue 12)",
    "sweep_main_job_efficiency": "main job (+horizon=6,10,20 optimizer=transpose,shooting, fig9, T = 6 s): "
                                 "end-to-end speed-up at least 0.9 of its ideal min(2, total / longest)",
    "cached_rerun_seconds": "cached rerun of the 6 calibrated jobs at most 1.5 s wall",
}


def _sweep(args, store, n_jobs, tmp):
    cmd = [sys.executable, "-m", "fpirhc.sweep", *args, f"store={store}", f"hydra.launcher.n_jobs={n_jobs}",
           f"hydra.sweep.dir={os.path.join(tmp, 'multirun', os.path.basename(store))}"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=1800)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"fpirhc.sweep exited {out.returncode}: {out.stderr.strip()[-500:]}")
    return wall


def _job_times(store):
    from ..runs.store import read_runs

    runs = read_runs(store)
    secs = [(f - s).total_seconds() for s, f in zip(runs.started, runs.finished)]
    span = (runs.finished.max() - runs.started.min()).total_seconds()
    return secs, span, runs


def ideal_speedup(job_seconds) -> float:
    """Best speed-up of 2 workers over jobs of these lengths: min(2, total / longest)."""
    return min(2.0, sum(job_seconds) / max(job_seconds))


def bench_main_job(repeats: int = 3, log=print) -> dict:
    """Median end-to-end walls of the main job with n_jobs = 1 and 2 (fresh store each), and the ideal."""
    walls, spans, jobs = {1: [], 2: []}, {1: [], 2: []}, []
    with tempfile.TemporaryDirectory(prefix="fpirhc-bench-main-") as tmp:
        for r in range(repeats):
            for n in (1, 2):
                store = os.path.join(tmp, f"store_{n}_{r}")
                log(f"sweep main job n_jobs={n} repeat {r + 1}/{repeats}")
                walls[n].append(_sweep(MAIN_JOB, store, n, tmp))
                secs, span, runs = _job_times(store)
                spans[n].append(span)
                if n == 1:
                    jobs.append(secs)
                if len(runs) != 6 or set(runs.status) != {"ok"}:
                    raise RuntimeError(f"main job: {len(runs)} runs, statuses {sorted(set(runs.status))}")
    per_job = [median(js) for js in zip(*jobs)]
    total, longest = sum(per_job), max(per_job)
    ideal = ideal_speedup(per_job)
    w1, w2 = median(walls[1]), median(walls[2])
    speedup = w1 / w2
    span_speedup = median(spans[1]) / median(spans[2])
    return dict(command="python -m fpirhc.sweep " + " ".join(MAIN_JOB), repeats=repeats, wall_1=w1, wall_2=w2,
                walls_1=walls[1], walls_2=walls[2], speedup=speedup, job_seconds=per_job, total_job_seconds=total,
                longest_job_seconds=longest, ideal_speedup=ideal, efficiency=speedup / ideal,
                span_1=median(spans[1]), span_2=median(spans[2]), span_speedup=span_speedup,
                span_efficiency=span_speedup / ideal)


def verdicts(out: dict) -> dict:
    s, e, c = out.get("sweep_speedup"), out.get("sweep_main_job_efficiency"), out.get("cached_rerun_seconds")
    return {"sweep_speedup_issue12": None if s is None else bool(s >= 1.85),
            "sweep_main_job_efficiency": None if e is None else bool(e >= 0.9),
            "cached_rerun_seconds": None if c is None else bool(c <= 1.5)}


def rows(out: dict) -> list:
    """The main job's table (title, header, rows) for the harness's output."""
    def f(v, fmt="{:.3g}"):
        return "-" if v is None else fmt.format(v)

    tables = []
    m = out.get("sweep_main_job")
    if m:
        tables.append(("sweep main job (fig9 T = 6 s, +horizon=6,10,20 x optimizer=transpose,shooting; medians)",
                       ["jobs [s]", "total / longest [s]", "ideal", "wall 1 / 2 jobs [s]", "speed-up",
                        "efficiency", "jobs' span 1 / 2 [s]", "span speed-up", "span efficiency"],
                       [[" ".join(f(x, "{:.2f}") for x in m["job_seconds"]),
                         f"{f(m['total_job_seconds'], '{:.2f}')} / {f(m['longest_job_seconds'], '{:.2f}')}",
                         f(m["ideal_speedup"], "{:.2f}x"), f"{f(m['wall_1'])} / {f(m['wall_2'])}",
                         f(m["speedup"], "{:.2f}x"), f(m["efficiency"], "{:.2f}"),
                         f"{f(m['span_1'])} / {f(m['span_2'])}", f(m["span_speedup"], "{:.2f}x"),
                         f(m["span_efficiency"], "{:.2f}")]]))
    return tables

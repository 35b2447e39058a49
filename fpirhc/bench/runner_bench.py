"""Runner section of the benchmark (issue 22): what a sweep costs beyond its science, at study size.

Every figure comes from whole ``python -m fpirhc.sweep`` commands (the default launcher, two workers) into fresh
stores, and from the runs tables they wrote (``loop_seconds``: the compiled loop's time of each run):

- ``sweep_overhead_ms_per_run``: a sweep of ``n_short`` short fig9 jobs (T = 0.05 s): ``(2 x (wall - start-up) -
  sum of loop seconds) / jobs``, i.e. what each run costs beyond its compiled loop on two workers; the start-up
  is the time from the command to the first job's start;
- ``sweep_10k_efficiency``: ``n_10k`` jobs of T = ``t_10k``: ideal / wall with ideal = sum of loop seconds / 2 +
  start-up; and ``cached_rerun_10k_seconds``: the same command again (every job cached);
- the 100,000-job study (``n_100k`` jobs of T = 0.01 s, ``record=summary``): ``first_job_100k_seconds`` (from the
  command to the first job's start), ``driver_peak_rss_mb`` (the driver's VmHWM at its end), its efficiency, and
  then on the store it made: ``store_read_runs_100k`` (``read_runs`` of every run), ``new_job_into_100k_seconds``
  (one new job into it: wall minus that job's compute) and ``cached_rerun_100k_seconds``;
- ``store_bytes_per_run``: a paper-length fig9 run (T = 6 s) at each recording level;
- ``store_steps_100_of_100k``: the steps of 100 runs of a synthetic 100,000-run store (20 steps each).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Optional

__all__ = ["bench_runner", "TARGETS", "verdicts", "rows", "QUICK", "FULL"]

TARGETS = {
    "sweep_overhead_ms_per_run": "per-run overhead through python -m fpirhc.sweep <= 5 ms (>= 1,000 short jobs)",
    "sweep_10k_efficiency": "10,000-job sweep end to end >= 0.85 of sum(compute) / 2 + start-up",
    "cached_rerun_10k_seconds": "cached rerun of the 10,000 jobs <= 3 s",
    "new_job_into_100k_seconds": "one new job into a 100,000-run store <= 2 s beyond its compute",
    "first_job_100k_seconds": "the first job of a 100,000-job sweep starts <= 3 s after the command",
    "driver_peak_rss_mb": "the driver's peak memory for 100,000 jobs under 1 GB",
    "store_read_runs_100k": "read_runs of 100,000 runs <= 1 s",
    "store_steps_100_of_100k": "steps of 100 runs out of a 100,000-run store <= 1 s",
}
QUICK = dict(n_short=200, n_10k=400, t_10k=0.1, n_100k=0, synthetic=2000)
"""``--quick`` (the test suite's run: every figure made and checked for sense, at sizes that take ~15 s instead
of the ~75 s the sizes before took, 1,000 / 2,000 jobs and a 20,000-run store); its runs are smaller than the
targets name, so :func:`verdicts` gives no verdict on them."""
FULL = dict(n_short=1000, n_10k=10000, t_10k=0.3, n_100k=100000, synthetic=100000)


PROC_EVERY = 0.25
"""Seconds between two readings of the sweep driver's /proc figures while it prints (see :func:`_sweep`)."""


def _sweep(args, store, cwd, stream: bool = False):
    """Run a sweep; ``(wall, launch time, first-job latency or None, driver VmHWM MB or None, stdout tail, driver CPU
    seconds or None)``. The driver's VmHWM (a high-water mark) and CPU time (cumulative) are read from /proc at most
    every :data:`PROC_EVERY` seconds of its output and at its summary lines (the last ones it prints): not at each of
    the ~2 lines a job, which cost this process (sharing the sweep's two cores) two file reads a line."""
    cmd = [sys.executable, "-m", "fpirhc.sweep", *args, f"store={store}", "hydra.launcher.n_jobs=2",
           f"hydra.sweep.dir={os.path.join(cwd, 'multirun', os.path.basename(store) + '-' + str(time.time_ns()))}"]
    env = {k: v for k, v in os.environ.items() if k != "FPIRHC_STORE"}
    t0 = time.time()
    p = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    first, hwm, tail, cpu, read_at = None, None, [], None, 0.0
    for line in p.stdout:
        now = time.time()
        if first is None and "] job " in line and " start " in line:
            first = now - t0
        last = "summary (" in line or " / cached " in line
        if last:
            tail.append(line.rstrip())
        if last or now - read_at >= PROC_EVERY:
            hwm, cpu, read_at = _hwm(p.pid) or hwm, _cpu(p.pid) or cpu, now
    p.wait()
    wall = time.time() - t0
    if p.returncode != 0:
        raise RuntimeError(f"fpirhc.sweep exited {p.returncode}: {' | '.join(tail)}")
    return wall, t0, first, hwm, tail, cpu


def _cpu(pid) -> Optional[float]:
    """CPU seconds (user + system) process ``pid`` has used itself (not its children), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _hwm(pid) -> Optional[float]:
    try:
        with open(f"/proc/{pid}/status") as f:
            for ln in f:
                if ln.startswith("VmHWM"):
                    return int(ln.split()[1]) / 1024
    except OSError:
        return None
    return None


def _figures(store, wall, t0, driver_cpu: Optional[float] = None) -> dict:
    from ..runs.store import read_runs

    runs = read_runs(store)
    loop = float(runs["loop_seconds"].sum()) if "loop_seconds" in runs else float("nan")
    started = min(r.timestamp() for r in runs["started"])
    startup = max(0.0, started - t0)
    n = len(runs)
    ideal = loop / 2 + startup
    return dict(jobs=n, wall=wall, startup=startup, loop_seconds=loop, ideal=ideal, efficiency=ideal / wall,
                overhead_ms_per_run=(2 * (wall - startup) - loop) / n * 1e3,
                in_worker_overhead_ms_median=float(((runs["finished"] - runs["started"]).dt.total_seconds()
                                                    - runs["loop_seconds"]).median() * 1e3),
                store_bytes=sum(p.stat().st_size for p in __import__("pathlib").Path(store).rglob("*.parquet")),
                where_ms_per_run=_where(runs, wall, t0, driver_cpu))


def _where(runs, wall: float, t0: float, driver_cpu: Optional[float]) -> dict:
    """Where the workers' time beyond the compiled loops went, in milliseconds per run (core time: the two workers'
    sum over the runs), from each run's ``started`` / ``finished`` / ``loop_seconds`` / ``pid``:

    - ``in_job``: from a job's start to its row (building, the nominal, the tables, the summary), minus its loop;
    - ``between_jobs``: from a job's row to the same worker's next job's start (its chunk's commits, the cached
      checks and locks of the next chunk, the wait for it);
    - ``worker_idle``: before a worker's first job (after the sweep's first) and after its last (until the end);
    - ``driver_cpu``: the driver's own CPU time over the sweep (composition, dispatch, the summary), which the
      workers share their two cores with;
    - ``total``: ``2 (wall - start-up) / runs`` minus the loops' share: what ``overhead_ms_per_run`` counts, which
      the first three add up to (the rest, ``residual``, is the clocks' disagreement and a worker's replacement)."""
    n = len(runs)
    if not n or "pid" not in runs:
        return {}
    import pandas as pd

    epoch = pd.Timestamp("1970-01-01", tz="UTC")
    start = (pd.to_datetime(runs["started"], utc=True) - epoch).dt.total_seconds().to_numpy()  # [s] since the epoch
    end = (pd.to_datetime(runs["finished"], utc=True) - epoch).dt.total_seconds().to_numpy()
    loop = runs["loop_seconds"].astype(float).fillna(0.0).to_numpy()
    first, finish = start.min(), t0 + wall
    in_job = float(((end - start) - loop).clip(min=0).sum())
    between = idle = 0.0
    for pid in runs["pid"].unique():
        pick = (runs["pid"] == pid).to_numpy()
        order = start[pick].argsort()
        s, e = start[pick][order], end[pick][order]
        between += float((s[1:] - e[:-1]).clip(min=0).sum())
        idle += float((s[0] - first) + max(0.0, finish - e[-1]))
    total = (2 * (wall - (first - t0)) - loop.sum()) / n * 1e3
    out = dict(in_job=in_job / n * 1e3, between_jobs=between / n * 1e3, worker_idle=idle / n * 1e3, total=total,
               driver_cpu=None if driver_cpu is None else driver_cpu / n * 1e3)
    out["residual"] = total - out["in_job"] - out["between_jobs"] - out["worker_idle"]
    return out


def _bytes_per_run(tmp, log) -> dict:
    from ..runs.jobs import JobSpec, execute_chunk
    from ..runs.scenarios import scenario_config
    from ..runs.store import run_id

    cfg = scenario_config("fig9")
    out = {}
    for level, every in (("full", 1), ("full", 10), ("horizons", 1), ("summary", 1)):
        s = os.path.join(tmp, f"bytes-{level}-{every}")
        execute_chunk([JobSpec(0, [], cfg, run_id(cfg), s, record=level, record_every=every)])
        out[f"{level}" + (f"_every_{every}" if every > 1 else "")] = sum(
            p.stat().st_size for p in __import__("pathlib").Path(s).rglob("*.parquet"))
    log(f"runner: bytes per paper-length fig9 run {out}")
    return out


def _synthetic_reads(tmp, n, log) -> dict:
    from ..runs import index as _index
    from ..runs.store import read_runs, read_steps
    from .store_bench import _base_result, _where_100, build_store

    path = os.path.join(tmp, "synthetic")
    base = _base_result(20)
    log(f"runner: a synthetic {n}-run store (20 steps a run, 1,000 runs a batch)")
    build = build_store(path, n, steps_rows=20, threads=2, result=base, batch=1000)
    _index.compact(path)
    t0 = time.perf_counter()
    runs = read_runs(path)
    t_runs = time.perf_counter() - t0
    t0 = time.perf_counter()
    steps = read_steps(path, where=_where_100(n))
    t_steps = time.perf_counter() - t0
    return dict(runs=n, build_seconds=build, read_runs_seconds=t_runs, steps_100_seconds=t_steps,
                n_read=len(runs), n_steps_runs=int(steps.run_id.nunique()))


def bench_runner(quick: bool = False, log=print, root: Optional[str] = None, **overrides) -> dict:
    """Run the runner section (see the module docstring); returns its JSON-ready dict."""
    p = dict(QUICK if quick else FULL, **overrides)
    tmp = tempfile.mkdtemp(prefix="fpirhc-runner-bench-", dir=root)
    out: dict = dict(settings=p)
    try:
        s = os.path.join(tmp, "short")
        log(f"runner: {p['n_short']} short jobs (T = 0.05 s)")
        wall, t0, first, hwm, _, cpu = _sweep(["T=0.05", f"cost.M=range(1,{p['n_short'] + 1})"], s, tmp)
        out["short"] = dict(_figures(s, wall, t0, cpu), first_job_seconds=first, driver_peak_rss_mb=hwm)
        log(f"runner: overhead {out['short']['overhead_ms_per_run']:.2f} ms per run, wall {wall:.1f} s")
        s = os.path.join(tmp, "study")
        n = p["n_10k"]
        log(f"runner: {n} jobs of T = {p['t_10k']} s")
        args = [f"T={p['t_10k']}", f"cost.M=range(1,{n + 1})"]
        wall, t0, first, hwm, _, cpu = _sweep(args, s, tmp)
        out["study"] = dict(_figures(s, wall, t0, cpu), first_job_seconds=first, driver_peak_rss_mb=hwm)
        wall_c, *_ = _sweep(args, s, tmp)
        out["study"]["cached_rerun_seconds"] = wall_c
        log(f"runner: efficiency {out['study']['efficiency']:.3f}, cached rerun {wall_c:.2f} s")
        if p["n_100k"]:
            s = os.path.join(tmp, "large")
            n = p["n_100k"]
            log(f"runner: {n} jobs of T = 0.01 s, record=summary")
            args = ["T=0.01", "record=summary", f"cost.M=range(1,{n + 1})"]
            wall, t0, first, hwm, _, cpu = _sweep(args, s, tmp)
            big = dict(_figures(s, wall, t0, cpu), first_job_seconds=first, driver_peak_rss_mb=hwm)
            from ..runs.store import read_runs
            t1 = time.perf_counter()
            big["read_runs_seconds"] = (read_runs(s), time.perf_counter() - t1)[1]
            wall_c, *_ = _sweep(args, s, tmp)
            big["cached_rerun_seconds"] = wall_c
            one, t_one, *_ = _sweep(["T=0.05", "cost.M=0.5", "record=summary"], s, tmp)
            runs = read_runs(s, where={"cost.M": 0.5})
            compute = float((runs["finished"] - runs["started"]).dt.total_seconds().iloc[0])
            big["new_job_seconds_beyond_compute"] = one - compute
            out["large"] = big
            log(f"runner: 100k first job {first}, peak {hwm} MB, new job {one - compute:.2f} s beyond compute")
        out["bytes_per_run"] = _bytes_per_run(tmp, log)
        out["synthetic"] = _synthetic_reads(tmp, p["synthetic"], log)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def keys(r: dict) -> dict:
    """The issue's bench keys from :func:`bench_runner`'s dict."""
    large = r.get("large") or {}
    return dict(sweep_overhead_ms_per_run=r["short"]["overhead_ms_per_run"],
                sweep_10k_efficiency=r["study"]["efficiency"],
                cached_rerun_10k_seconds=r["study"]["cached_rerun_seconds"],
                first_job_100k_seconds=large.get("first_job_seconds"),
                driver_peak_rss_mb=large.get("driver_peak_rss_mb", r["study"].get("driver_peak_rss_mb")),
                new_job_into_100k_seconds=large.get("new_job_seconds_beyond_compute"),
                store_read_runs_100k=large.get("read_runs_seconds", r["synthetic"]["read_runs_seconds"]),
                store_steps_100_of_100k=r["synthetic"]["steps_100_seconds"],
                store_bytes_per_run=r["bytes_per_run"])


def verdicts(out: dict) -> dict:
    k = out.get("runner_keys") or {}

    def at_most(key, bound):
        v = k.get(key)
        return None if v is None else bool(v <= bound)

    settings = (out.get("runner") or {}).get("settings", {})
    full = settings.get("n_100k")
    short_sized = settings.get("n_short", 0) >= 1000  # the sizes the targets name (not --quick's)
    study_sized = settings.get("n_10k", 0) >= 10000
    eff = k.get("sweep_10k_efficiency")
    return {"sweep_overhead_ms_per_run": at_most("sweep_overhead_ms_per_run", 5.0) if short_sized else None,
            "sweep_10k_efficiency": None if eff is None or not study_sized else bool(eff >= 0.85),
            "cached_rerun_10k_seconds": at_most("cached_rerun_10k_seconds", 3.0) if study_sized else None,
            "new_job_into_100k_seconds": at_most("new_job_into_100k_seconds", 2.0),
            "first_job_100k_seconds": at_most("first_job_100k_seconds", 3.0),
            "driver_peak_rss_mb": at_most("driver_peak_rss_mb", 1024.0) if full else None,
            "store_read_runs_100k": at_most("store_read_runs_100k", 1.0) if full else None,
            "store_steps_100_of_100k": at_most("store_steps_100_of_100k", 1.0) if full else None}


def rows(out: dict) -> list:
    r = out.get("runner")
    if not r:
        return []

    def f(v, fmt="{:.3g}"):
        return "-" if v is None else fmt.format(v)

    tabs = []
    body = []
    for name in ("short", "study", "large"):
        x = r.get(name)
        if not x:
            continue
        body.append([name, x["jobs"], f(x["wall"]), f(x["startup"]), f(x["loop_seconds"]), f(x["efficiency"]),
                     f(x["overhead_ms_per_run"]), f(x["in_worker_overhead_ms_median"]), f(x.get("first_job_seconds")),
                     f(x.get("driver_peak_rss_mb"), "{:.0f}"), f(x.get("cached_rerun_seconds")),
                     f(x["store_bytes"] / max(x["jobs"], 1), "{:.0f}")])
    tabs.append(("runner: sweeps through python -m fpirhc.sweep (2 workers)",
                 ["sweep", "jobs", "wall [s]", "start-up [s]", "sum loop [s]", "efficiency", "overhead [ms/run]",
                  "in-worker overhead [ms]", "first job [s]", "driver peak [MB]", "cached rerun [s]", "bytes/run"],
                 body))
    parts = ("in_job", "between_jobs", "worker_idle", "residual", "total", "driver_cpu")
    body = [[name, *(f((r[name].get("where_ms_per_run") or {}).get(k)) for k in parts)]
            for name in ("short", "study", "large") if r.get(name)]
    tabs.append(("runner: where the workers' time beyond the loops went [ms per run, core time of both workers]",
                 ["sweep", "in the job", "between jobs (commits, next chunk)", "worker idle (first, last)",
                  "residual", "total (= overhead)", "driver CPU"], body))
    b = r.get("bytes_per_run") or {}
    tabs.append(("runner: bytes a paper-length fig9 run stores, by recording level", list(b), [list(b.values())]))
    return tabs

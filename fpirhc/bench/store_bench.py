"""Store section of the benchmark: synthetic stores of 1,000 and 10,000 runs, and how fast they read.

The stores are written by the store's own writer (:meth:`fpirhc.runs.store.Store.write_batch`, 100 runs a
batch under their locks, the runs file last) from one short real fig9 result: every run gets its own configuration
(``optimizer.A`` and ``horizon`` vary, so every run id differs) and its own summary numbers, the steps
and horizons tables of that result (``steps_rows`` rows each). Then, medians over ``repeats``:

- ``runs``: :func:`fpirhc.runs.store.read_runs` of the whole store after ``python -m fpirhc.store compact``;
- ``runs_where``: ``read_runs(where={"horizon": h, "optimizer.A": [..100 values..]})`` selecting 100 runs;
- ``steps_100``: :func:`~fpirhc.runs.store.read_steps` of 100 runs (by ``where=``);
- ``runs_uncompacted``: the whole runs table with the index removed (every runs file read on its own);
- ``compact``: rebuilding the index from scratch.

The 10,000-run store is the 1,000-run store grown by 9,000 runs (same writer), so it is built once.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from statistics import median
from typing import Optional

import numpy as np

__all__ = ["build_store", "bench_store", "SIZES", "TARGETS", "synthetic_rows"]

SIZES = (1000, 10000)
TARGETS = {
    "store_read_runs_10000": "store.read_runs on 10,000 runs <= 0.5 s",
    "store_read_where_10000": "a where= read of 100 of 10,000 runs faster than the whole read",
    "store_read_steps_100_of_10000": "steps of 100 runs out of a 10,000-run store <= 2 s",
}
HORIZONS = (6, 8, 10, 20)


def _base_result(steps_rows: int):
    import warnings

    from ..runs.scenarios import scenario_config
    from ..runs.simulate import simulate_config

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate_config(scenario_config("fig9", T=steps_rows * 1e-3, **{"optimizer.iterations": 1}))


def synthetic_rows(start: int, stop: int, result):
    """``(config, run_id, runs row)`` of synthetic runs ``start .. stop - 1`` built on ``result``."""
    from ..runs.config import apply_overrides
    from ..runs.store import result_row, run_id

    rng = np.random.default_rng(start)
    for i in range(start, stop):
        cfg = apply_overrides(result.config, {"horizon": HORIZONS[i % len(HORIZONS)],
                                              "optimizer.A": round(1e-3 * (1 + i * 1e-5), 12)})
        row = result_row(cfg, result, status="ok" if i % 50 else "diverged")
        for k in ("rms_error", "delay_q1"):
            if isinstance(row.get(k), float):
                row[k] = float(row[k] * (1 + 0.1 * rng.standard_normal()))
        yield cfg, run_id(cfg), row


def build_store(path, n: int, start: int = 0, steps_rows: int = 200, threads: int = 4, result=None,
                batch: int = 100) -> float:
    """Write runs ``start .. n - 1`` into the store at ``path``, ``batch`` runs a batch
    (:meth:`Store.write_batch`, each batch under its runs' locks); returns seconds."""
    import itertools

    from ..runs.store import BatchItem, Store

    result = result or _base_result(steps_rows)
    store = Store(path)
    steps, horizons = result.step_columns, result.horizon_columns

    def one(chunk):
        with store.lock_many([rid for _, rid, _ in chunk]):
            store.write_batch([BatchItem(rid, row, steps, horizons) for _, rid, row in chunk])

    rows = synthetic_rows(start, n, result)
    chunks = iter(lambda: list(itertools.islice(rows, max(1, batch))), [])
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=threads) as ex:  # fsync waits overlap; each batch under its runs' locks
        for _ in ex.map(one, chunks):
            pass
    return time.perf_counter() - t0


def _timed(fn, repeats: int) -> tuple[float, list, object]:
    walls, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return median(walls), walls, out


def _where_100(n: int) -> dict:
    """A where= filter selecting exactly 100 of the first ``n`` synthetic runs (one horizon, 100 gains)."""
    h = HORIZONS[0]
    ids = [i for i in range(n) if i % len(HORIZONS) == 0][:100]
    return {"horizon": h, "optimizer.A": [round(1e-3 * (1 + i * 1e-5), 12) for i in ids]}


def _measure(path, n: int, repeats: int) -> dict:
    from ..runs import index as _index
    from ..runs.store import read_runs, read_steps

    t0 = time.perf_counter()
    for seg in _index.segments(path):
        os.remove(seg)
    c = _index.compact(path)
    compact_s = time.perf_counter() - t0
    runs_s, runs_walls, runs = _timed(lambda: read_runs(path), repeats)
    where = _where_100(n)
    where_s, where_walls, sel = _timed(lambda: read_runs(path, where=where), repeats)
    steps_s, steps_walls, steps = _timed(lambda: read_steps(path, where=where), repeats)
    out = dict(runs=runs_s, runs_where=where_s, steps_100=steps_s, compact=compact_s,
               walls=dict(runs=runs_walls, runs_where=where_walls, steps_100=steps_walls),
               n_runs=int(len(runs)), n_where=int(len(sel)), n_steps_rows=int(len(steps)),
               n_steps_runs=int(steps["run_id"].nunique()) if len(steps) else 0, index_rows=c["rows"])
    if n <= 1000:  # the whole store file by file (what every read cost before the index)
        segs = _index.segments(path)
        saved = [seg.with_name("." + seg.name + ".saved") for seg in segs]
        for a, b in zip(segs, saved):
            os.replace(a, b)
        try:
            out["runs_uncompacted"], out["walls"]["runs_uncompacted"], _ = _timed(lambda: read_runs(path), 1)
        finally:
            for a, b in zip(segs, saved):
                os.replace(b, a)
    return out


def bench_store(sizes=SIZES, repeats: int = 3, steps_rows: int = 200, log=print, root: Optional[str] = None) -> dict:
    """Build the stores (growing one store) and time the reads; ``store_read_seconds`` per size and kind."""
    tmp = tempfile.mkdtemp(prefix="fpirhc-store-bench-", dir=root)
    path = os.path.join(tmp, "store")
    res = dict(sizes=list(sizes), steps_rows=steps_rows, repeats=repeats, build_seconds={}, seconds={}, details={})
    try:
        result = _base_result(steps_rows)
        have = 0
        for n in sorted(sizes):
            log(f"store: writing runs {have}..{n - 1} with Store.write_batch ({steps_rows} steps rows each)")
            res["build_seconds"][str(n)] = build_store(path, n, start=have, steps_rows=steps_rows, result=result)
            have = n
            log(f"store: reading the {n}-run store ({repeats} repeats)")
            m = _measure(path, n, repeats)
            res["details"][str(n)] = m
            res["seconds"][str(n)] = {k: m[k] for k in ("runs", "runs_where", "steps_100", "compact",
                                                       "runs_uncompacted") if k in m}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return res


def verdicts(store_read_seconds: dict) -> dict:
    s = store_read_seconds.get("10000")
    if not s:
        return {k: None for k in TARGETS}
    return {"store_read_runs_10000": bool(s["runs"] <= 0.5),
            "store_read_where_10000": bool(s["runs_where"] < s["runs"]),
            "store_read_steps_100_of_10000": bool(s["steps_100"] <= 2.0)}


def rows(out: dict) -> list:
    """The store table (title, header, rows) for the harness's output."""
    s = out.get("store_read_seconds")
    if not s:
        return []

    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)

    build = (out.get("store") or {}).get("build_seconds", {})
    kinds = ["runs", "runs_where", "steps_100", "runs_uncompacted", "compact"]
    return [("store reads (synthetic stores written by Store.write; medians, seconds)",
             ["runs in store", "read_runs", "where= (100 runs)", "steps of 100 runs", "read_runs without index",
              "compact from scratch", "build"],
             [[n] + [f(s[n].get(k)) for k in kinds] + [f(build.get(n), "{:.0f}")] for n in s])]

"""``from fpirhc import store``: the Parquet result store; the code is :mod:`fpirhc.runs.store` (re-exported).

``python -m fpirhc.store compact [--store PATH]`` rebuilds the store's compacted runs index
(:mod:`fpirhc.runs.index`); ``python -m fpirhc.store verify [--store PATH] [--repair]`` checks every
committed run's files against the checksums in its runs row, lists the damaged runs and, with
``--repair``, recomputes them through the normal job path (:func:`fpirhc.runs.launcher.run_specs`).
:func:`main` is that command.
"""
import sys as _sys

from .runs.index import compact  # noqa: F401
from .runs.store import *  # noqa: F401,F403
from .runs.store import __all__  # noqa: F401

_PROG = "python -m fpirhc.store"


def _plain(v):
    import numpy as np

    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _config_of(row: dict, rid: str):
    """The SimulationConfig a runs row was computed from, or None if it does not give back run id ``rid``."""
    import math

    from .runs.config import SimulationConfig, apply_overrides, flatten
    from .runs.store import run_id

    defaults = flatten(SimulationConfig())
    over = {}
    for k, d in defaults.items():
        if k not in row:
            return None
        v = _plain(row[k])
        if d is None and isinstance(v, float) and math.isnan(v):
            v = None
        over[k] = v
    try:
        cfg = apply_overrides(SimulationConfig(), over)
    except Exception:  # noqa: BLE001 - a row this code cannot rebuild
        return None
    return cfg if run_id(cfg) == rid else None


def _indexed_row(store, rid: str):
    """The runs row of ``rid`` as the compacted index last saw it (for a runs file that is now unreadable)."""
    from .runs.index import _load_index

    try:
        t = _load_index(store)
        if t is None:
            return None
        df = t.to_pandas()
        df = df[df["_file"] == rid]
        return df.iloc[0].to_dict() if len(df) else None
    except Exception:  # noqa: BLE001
        return None


def damaged_runs(store) -> tuple[int, list]:
    """``(runs checked, [(run id, why, row or None)])`` of every committed run whose files do not verify."""
    import pyarrow.parquet as pq

    from .runs.store import Store

    s = Store(store)
    files = s.files("runs")
    out = []
    for p in files:
        rid = p.stem
        try:
            row = pq.read_table(p).to_pandas().iloc[0].to_dict()
        except Exception as e:  # noqa: BLE001
            out.append((rid, f"runs file unreadable ({type(e).__name__})", _indexed_row(s.path, rid)))
            continue
        why = s.damage(rid, row)
        if why:
            out.append((rid, why, row))
    return len(files), out


def verify(store, repair: bool = False) -> int:
    """``python -m fpirhc.store verify``: list damaged runs, recompute them with ``repair``; exit code."""
    from .runs.jobs import JobSpec
    from .runs.store import Store

    s = Store(store)
    n, bad = damaged_runs(s.path)
    for rid, why, row in bad:
        shown = str(row.get("overrides") or "") if row else ""
        print(f"damaged  run {rid}: {why}" + (f" ({shown})" if shown else ""))
    if not bad:
        print(f"store {s.path}: all {n} runs verified")
        return 0
    print(f"store {s.path}: {len(bad)} of {n} runs damaged" + ("" if repair else " (--repair recomputes them)"))
    if not repair:
        return 1
    from .runs.index import compact as _compact
    from .runs.launcher import run_specs

    specs, cannot = [], []
    for i, (rid, why, row) in enumerate(bad):
        cfg = _config_of(row, rid) if row else None
        if cfg is None:
            cannot.append(rid)
            print(f"cannot repair run {rid}: its config is unknown (runs file unreadable and not in the runs "
                  f"index); rerun the sweep that made it")
            continue
        over = str(row.get("overrides") or "").split()
        specs.append(JobSpec(i, over, cfg, rid, str(s.path), False, False))
    out = run_specs(specs, n_jobs=1, progress=False)
    with __import__("contextlib").suppress(Exception):
        _compact(s.path)
    n, still = damaged_runs(s.path)
    statuses = ", ".join(f"run {sp.run_id} {out.get(sp.num, {}).get('status', 'lost')}" for sp in specs)
    print(f"repaired: {statuses or 'nothing'}; store {s.path}: "
          + (f"all {n} runs verified" if not still else f"{len(still)} of {n} runs still damaged"))
    return 0 if not still else 1


def main(argv=None) -> int:
    """``python -m fpirhc.store compact|verify [--store PATH] [--repair]`` (exit 2 if PATH is not a store)."""
    import argparse

    from .runs.index import summary_line
    from .runs.store import resolve_store

    ap = argparse.ArgumentParser(prog=_PROG, description="fpirhc result store maintenance")
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compact", help="rebuild the compacted runs index (<store>/index/runs.parquet)")
    c.add_argument("--store", default=None, help="store folder (default $FPIRHC_STORE or ./results)")
    v = sub.add_parser("verify", help="check every run's files against their checksums; exit 1 if any is damaged")
    v.add_argument("--store", default=None, help="store folder (default $FPIRHC_STORE or ./results)")
    v.add_argument("--repair", action="store_true", help="recompute the damaged runs (their configs, as a sweep would)")
    a = ap.parse_args(argv)
    store = resolve_store(a.store)
    if not (store / "runs").is_dir():
        print(f"{_PROG}: error: {store} is not a store (no runs/ folder)", file=_sys.stderr)
        return 2
    if a.cmd == "verify":
        return verify(store, repair=a.repair)
    print(summary_line(compact(store)))
    return 0


if __name__ == "__main__":
    _sys.exit(main())

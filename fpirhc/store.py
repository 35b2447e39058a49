"""``from fpirhc import store``: the Parquet result store; the code is :mod:`fpirhc.runs.store` (re-exported).

``python -m fpirhc.store compact [--store PATH]`` brings the store's runs index up to date
(:mod:`fpirhc.runs.index`); ``python -m fpirhc.store verify [--store PATH] [--repair]`` checks every
committed run's files against the checksums in its runs row and every runs file's pages, lists the damaged
runs and the orphaned data files (a batch killed before its commit) and, with ``--repair``, recomputes the
runs through the normal job path (:func:`fpirhc.runs.launcher.run_specs`) and removes the orphans.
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


def _indexed_rows(store, stem: str) -> list:
    from .runs.index import indexed_rows

    return indexed_rows(store, stem)


def damaged_runs(store) -> tuple[int, list]:
    """``(runs checked, [(run id, why, row or None)])`` of every committed run whose files do not verify,
    and of every run whose runs file cannot be read (its row from the index, if the index has it)."""
    from .runs.store import Store
    from .runs.tables import unreadable_reason

    s = Store(store)
    out, seen = [], set()
    for p in s.files("runs"):
        why = unreadable_reason(p)
        if why:
            rows = _indexed_rows(s.path, p.stem)
            for r in rows:
                out.append((r["run_id"], f"runs file {p.name} unreadable ({why})", r))
                seen.add(r["run_id"])
            if not rows:
                out.append((p.stem, f"runs file {p.name} unreadable ({why}); its runs are unknown", None))
    cat = s.catalog().refresh(force=True)
    for rid, row in sorted(cat.rows.items()):
        if rid in seen:
            continue
        why = cat.damage(row)
        if why:
            out.append((rid, why, s.run_row(rid)))
    return len(cat.rows) + len(seen), out


def orphans(store) -> list:
    """Data files no runs file names (a batch killed before its commit, or left by a removed run), and
    temporary files of a writer that died (its pid gone on this host, or older than an hour)."""
    import time

    import pyarrow.parquet as pq

    from .runs.store import Store

    s = Store(store)
    named = set()
    for p in s.files("runs"):
        named.add(p.stem)
        try:
            t = pq.read_table(p, columns=["batch"]) if "batch" in pq.read_schema(p).names else None
        except Exception:  # noqa: BLE001 - an unreadable runs file: its own stem is all we know
            continue
        if t is not None:
            named.update(b for b in t.column("batch").to_pylist() if b)
    from .runs.batch import dead_temp

    out = []
    for ds in ("runs", "steps", "horizons"):
        d = s.path / ds
        if not d.is_dir():
            continue
        for p in d.iterdir():
            if p.name.startswith("."):
                if p.name.endswith(".tmp") and (dead_temp(p.name) or time.time() - p.stat().st_mtime > 3600):
                    out.append(p)
            elif ds == "runs":
                continue
            elif p.suffix == ".parquet" and p.stem not in named:
                out.append(p)
    return sorted(out)


def verify(store, repair: bool = False) -> int:
    """``python -m fpirhc.store verify``: list damaged runs and orphaned files; with ``repair`` recompute the
    runs and remove the orphans; exit code 0 (all verified) or 1."""
    from .runs.jobs import JobSpec
    from .runs.store import Store

    s = Store(store)
    n, bad = damaged_runs(s.path)
    lost = orphans(s.path)
    for rid, why, row in bad:
        shown = str(row.get("overrides") or "") if row else ""
        print(f"damaged  run {rid}: {why}" + (f" ({shown})" if shown else ""))
    for p in lost:
        print(f"orphan   {p.relative_to(s.path)}: no committed run names it" + ("" if repair else " (--repair removes it)"))
    if not bad and not lost:
        print(f"store {s.path}: all {n} runs verified")
        return 0
    print(f"store {s.path}: {len(bad)} of {n} runs damaged, {len(lost)} orphaned files"
          + ("" if repair else " (--repair recomputes the runs and removes the orphans)"))
    if not repair:
        return 1
    for p in lost:
        with __import__("contextlib").suppress(OSError):
            p.unlink()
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
        rec = row.get("record") if isinstance(row.get("record"), str) and row.get("record") else "full"
        every = row.get("record_every")
        every = int(every) if isinstance(every, (int, float)) and every == every and every >= 1 else 1
        specs.append(JobSpec(i, over, cfg, rid, str(s.path), False, False, record=rec, record_every=every))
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

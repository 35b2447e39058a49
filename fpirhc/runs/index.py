"""The store's compacted runs index: ``<store>/index/runs.parquet``, one Parquet file of every runs row.

``python -m fpirhc.store compact [--store PATH]`` (and the end of every sweep) rebuilds it: each row of
``runs/<run_id>.parquet`` plus the identity of the file it was read from (inode, mtime in ns, size),
written under a temporary name and :func:`os.replace`-d into place, so readers see the old index or the
new one, never a partial one. A rebuild reuses the rows whose file is unchanged (cheap on a big store).

Readers (:func:`read_runs_table`) never trust the index blindly: they list ``runs/`` (one ``scandir`` and
a stat per file) and take an index row only if its file still exists with the same identity; every other
runs file (newer than the index: a sweep killed before compaction, a concurrent sweep, a recomputed run)
is read on its own, and rows of deleted files are dropped. So a stale, missing or unreadable index costs
time, never a result; two sweeps compacting at once each replace the file atomically with a snapshot
that is correct on its own.
"""
from __future__ import annotations

import contextlib
import os
import time
import warnings
from pathlib import Path
from typing import Optional

import pyarrow as pa
import pyarrow.parquet as pq

from .tables import combine, read_file, write_file

__all__ = ["INDEX_FILE", "compact", "read_runs_table", "index_path", "scan_runs", "summary_line"]

INDEX_FILE = Path("index") / "runs.parquet"
FORMAT = "1"
_META_KEY = b"fpirhc_runs_index"
_ID_COLS = ("_file", "_file_ino", "_file_mtime_ns", "_file_size")


def index_path(store) -> Path:
    return Path(store) / INDEX_FILE


def _identity(st) -> tuple:
    return (int(st.st_ino), int(st.st_mtime_ns), int(st.st_size))


def scan_runs(store) -> dict:
    """``{file stem: (ino, mtime_ns, size)}`` of the committed runs files (hidden temp files excluded)."""
    d = Path(store) / "runs"
    out = {}
    try:
        with os.scandir(d) as it:
            for e in it:
                name = e.name
                if name.endswith(".parquet") and not name.startswith("."):
                    with contextlib.suppress(FileNotFoundError):
                        out[name[:-8]] = _identity(e.stat())
    except FileNotFoundError:
        pass
    return out


def _load_index(store) -> Optional[pa.Table]:
    p = index_path(store)
    if not p.exists():
        return None
    try:
        t = pq.read_table(p)
    except Exception as e:  # noqa: BLE001 - an unreadable index is only a slower read
        warnings.warn(f"fpirhc.store: ignoring unreadable runs index {p}: {type(e).__name__}: {e}", stacklevel=4)
        return None
    meta = t.schema.metadata or {}
    if meta.get(_META_KEY) != FORMAT.encode() or any(c not in t.column_names for c in _ID_COLS):
        warnings.warn(f"fpirhc.store: ignoring runs index {p} of an unknown format (rebuild: python -m "
                      f"fpirhc.store compact)", stacklevel=4)
        return None
    return t


def _valid_rows(index: pa.Table, files: dict) -> pa.Table:
    """The index rows whose runs file is still there, unchanged."""
    stems = index.column("_file").to_pylist()
    ino = index.column("_file_ino").to_pylist()
    mt = index.column("_file_mtime_ns").to_pylist()
    size = index.column("_file_size").to_pylist()
    mask = [files.get(s) == (a, b, c) for s, a, b, c in zip(stems, ino, mt, size)]
    return index.filter(pa.array(mask, type=pa.bool_()))


def _fresh(store, files: dict, have: set, with_identity: bool) -> list:
    """The runs files not covered by the index, read (each with the identity of what was read).

    Many files (an index built from scratch) are read by a few threads: pyarrow decodes without the GIL.
    """
    d = Path(store) / "runs"
    stems = sorted(set(files) - have)

    def one(stem):
        t, st = read_file(d / f"{stem}.parquet", stacklevel=6)
        if t is None or not with_identity:
            return t
        ino, mt, size = _identity(st)
        n = t.num_rows
        return t.append_column("_file", pa.array([stem] * n, pa.string())) \
                .append_column("_file_ino", pa.array([ino] * n, pa.int64())) \
                .append_column("_file_mtime_ns", pa.array([mt] * n, pa.int64())) \
                .append_column("_file_size", pa.array([size] * n, pa.int64()))

    if len(stems) < 64:
        tables = [one(s) for s in stems]
    else:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=4) as ex:
            tables = list(ex.map(one, stems))
    return [t for t in tables if t is not None]


def read_runs_table(store) -> tuple[Optional[pa.Table], list]:
    """Every committed runs row: the valid part of the index + the runs files it does not cover.

    Returns :func:`fpirhc.runs.tables.combine`'s ``(table, leftovers)`` (no identity columns).
    """
    files = scan_runs(store)
    if not files:
        return None, []
    index = _load_index(store)
    tables, have = [], set()
    if index is not None:
        valid = _valid_rows(index, files)
        have = set(valid.column("_file").to_pylist())
        tables.append(valid.drop_columns(list(_ID_COLS)).replace_schema_metadata(None))
    tables += _fresh(store, files, have, with_identity=False)
    return combine(tables)


def compact(store) -> dict:
    """Rebuild ``<store>/index/runs.parquet`` atomically; returns counts (rows, reused, read, left out).

    An index that already covers every runs file, unchanged, and nothing else, is left as it is (a cached
    rerun does not touch the store)."""
    t0 = time.perf_counter()
    store = Path(store)
    files = scan_runs(store)
    index = _load_index(store) if files else None
    tables, have, reused = [], set(), 0
    if index is not None:
        valid = _valid_rows(index, files)
        have = set(valid.column("_file").to_pylist())
        reused = valid.num_rows
        tables.append(valid.replace_schema_metadata(None))
    dest = index_path(store)
    if index is not None and reused == index.num_rows and not set(files) - have:
        # every runs file is in the index unchanged, nothing else in it: the rebuild would be this file
        return dict(rows=reused, reused=reused, read=0, left_out=0, seconds=time.perf_counter() - t0,
                    path=str(dest), unchanged=True)
    fresh = _fresh(store, files, have, with_identity=True)
    table, left = combine(tables + fresh)
    if table is None:
        table = pa.table({c: pa.array([], pa.int64() if c != "_file" else pa.string()) for c in _ID_COLS})
    write_file(table.replace_schema_metadata({_META_KEY: FORMAT.encode()}), dest)  # atomic, like every run file
    return dict(rows=table.num_rows, reused=reused, read=len(fresh), left_out=len(left),
                seconds=time.perf_counter() - t0, path=str(dest), unchanged=False)


def summary_line(r: dict) -> str:
    """One line describing a :func:`compact` result."""
    left = f", {r['left_out']} left out: columns typed unlike the others, read from their files" if r["left_out"] else ""
    how = "already up to date" if r.get("unchanged") else f"{r['reused']} unchanged, {r['read']} read{left}"
    return f"runs index {r['path']}: {r['rows']} runs ({how}) in {r['seconds']:.2f}s"

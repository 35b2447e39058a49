"""The store's runs index: a few Parquet segments in ``<store>/index/`` holding copies of the runs rows.

Every committed runs row lives in a runs file (``runs/<batch>.parquet`` of many rows, or the first layout's
``runs/<run_id>.parquet`` of one). Reading them one file at a time would cost a file open per batch, so
``python -m fpirhc.store compact`` (and the end of every sweep) copies the rows into index segments
(``index/seg-<time>.parquet``), each row with the identity (inode, mtime in ns, size) of the file it was read
from. Compaction is incremental: it writes one new segment holding only the runs files no segment covers,
then merges the smallest segments while there are more than :data:`MAX_SEGMENTS`, so its cost is what is new
plus an occasional merge; the first layout's single ``index/runs.parquet`` is read as a segment too. Every
segment is written under a temporary name and :func:`os.replace`-d into place.

Readers (:func:`read_runs_table`) never trust a segment blindly: they list ``runs/`` (one ``scandir``) and take
a segment's rows of a file only if the file still exists with the same identity; every other runs file (newer
than the index: a sweep killed before compaction, a concurrent sweep) is read on its own, and rows of
deleted files are dropped. A run id committed more than once (a recompute) keeps the row committed last
(:func:`latest_rows`: the later batch). A stale, missing or unreadable
segment costs time, never a result.
"""
from __future__ import annotations

import contextlib
import os
import time
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .tables import combine, merged, read_file, write_file

__all__ = ["INDEX_DIR", "INDEX_FILE", "compact", "read_runs_table", "index_path", "scan_runs", "summary_line",
           "latest_rows", "MAX_SEGMENTS", "segments", "read_index", "indexed_rows", "scan_segments"]

INDEX_DIR = Path("index")
INDEX_FILE = INDEX_DIR / "runs.parquet"
"""The first layout's single index file (still read, merged away by the next compaction that merges)."""
FORMATS = ("1", "2")
_META_KEY = b"fpirhc_runs_index"
_ID_COLS = ("_file", "_file_ino", "_file_mtime_ns", "_file_size")
_KEY_COLS = ("run_id", "status") + _ID_COLS
"""What compaction reads of the segments to decide (the rows of files gone or superseded, what is covered)."""
MAX_SEGMENTS = 4
"""More segments than this after a compaction: the smallest are merged into one."""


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


def scan_segments(store) -> dict:
    """``{segment name: (ino, mtime_ns, size)}`` of the index segments (a compaction, or a segment rewritten,
    changes it)."""
    out = {}
    for p in _segment_paths(store):
        with contextlib.suppress(FileNotFoundError):
            out[p.name] = _identity(os.stat(p))
    return out


def _segment_paths(store) -> list:
    d = Path(store) / INDEX_DIR
    try:
        names = sorted(n for n in os.listdir(d) if n.endswith(".parquet") and not n.startswith(".")
                       and (n == INDEX_FILE.name or n.startswith("seg-")))
    except FileNotFoundError:
        return []
    return [d / n for n in names]


def segments(store) -> list:
    """The index segment files of ``store`` (oldest first)."""
    return _segment_paths(store)


def read_index(store) -> Optional[pa.Table]:
    """Every row of every readable segment (with the identity columns), as one table (None: no segment)."""
    tables = [t for t in (_load_segment(p) for p in _segment_paths(store)) if t is not None]
    return combine(tables)[0] if tables else None


def _load_segment(p: Path, columns=None) -> Optional[pa.Table]:
    try:
        t, _ = read_file(p, stacklevel=6, warn=False, columns=columns)
    except FileNotFoundError:  # merged away by a concurrent compaction
        return None
    if t is None:
        warnings.warn(f"fpirhc.store: ignoring unreadable runs index segment {p}", stacklevel=5)
        return None
    meta = t.schema.metadata or {}
    if meta.get(_META_KEY, b"").decode() not in FORMATS or any(c not in t.column_names for c in _ID_COLS):
        warnings.warn(f"fpirhc.store: ignoring runs index segment {p} of an unknown format (rebuild: python -m "
                      f"fpirhc.store compact)", stacklevel=5)
        return None
    return t.replace_schema_metadata(None)


def _valid_rows(seg: pa.Table, files: dict) -> pa.Table:
    """The rows of segment ``seg`` whose runs file is still there, unchanged."""
    if seg.num_rows == 0:
        return seg
    enc = seg.column("_file").combine_chunks().dictionary_encode()
    idx = enc.indices.to_numpy(zero_copy_only=False)
    stems = enc.dictionary.to_pylist()
    codes, first = np.unique(idx, return_index=True)
    ino = seg.column("_file_ino").to_numpy()[first]
    mt = seg.column("_file_mtime_ns").to_numpy()[first]
    size = seg.column("_file_size").to_numpy()[first]
    ok = np.zeros(len(stems), bool)
    for c, a, b, s in zip(codes, ino, mt, size):
        ok[c] = files.get(stems[c]) == (int(a), int(b), int(s))
    if ok.all():
        return seg
    return seg.filter(pa.array(ok[idx], type=pa.bool_()))


def _read_fresh(store, stems, bad: Optional[dict] = None, merge: bool = False) -> list:
    """The runs files ``stems``, read, each row with the identity of the file read (``_ID_COLS``).

    Many files are read by a few threads: pyarrow decodes without the GIL. ``bad``: filled with
    ``{stem: why}`` of the files that could not be read (they are skipped with a warning). ``merge``: read
    :data:`MERGE_FILES` at a time, consecutive files of one schema made one table (:func:`~fpirhc.runs.tables.merged`).
    """
    d = Path(store) / "runs"

    def one(stem):
        t, st = read_file(d / f"{stem}.parquet", stacklevel=7)
        if t is None:
            if bad is not None and (d / f"{stem}.parquet").exists():
                from .tables import unreadable_reason
                bad[stem] = unreadable_reason(d / f"{stem}.parquet") or "unreadable"
            return None
        ino, mt, size = _identity(st)
        n = t.num_rows
        return t.append_column("_file", pa.array([stem] * n, pa.string())) \
                .append_column("_file_ino", pa.array([ino] * n, pa.int64())) \
                .append_column("_file_mtime_ns", pa.array([mt] * n, pa.int64())) \
                .append_column("_file_size", pa.array([size] * n, pa.int64()))

    stems = sorted(stems)
    if len(stems) < 64:
        tables = [t for t in (one(s) for s in stems) if t is not None]
        return merged(tables) if merge else tables
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(max_workers=4) as ex:
        if not merge:
            return [t for t in ex.map(one, stems) if t is not None]
        out: list = []
        for i in range(0, len(stems), MERGE_FILES):
            out.extend(merged([t for t in ex.map(one, stems[i:i + MERGE_FILES]) if t is not None]))
        return out


MERGE_FILES = 16
"""Runs files a compaction reads before merging their tables (:func:`~fpirhc.runs.tables.merged`)."""


def _n_files(tables: list) -> int:
    """How many runs files the tables of :func:`_read_fresh` hold (an empty table is one file)."""
    return sum(pc.count_distinct(t.column("_file")).as_py() if t.num_rows else 1 for t in tables)


def _gather(store, files: dict, bad: Optional[list] = None, lost: Optional[dict] = None, columns=None,
            merge: bool = False):
    """``(segments [(path, rows, valid rows)], fresh tables)``: every committed row once per file, with identity.

    ``bad``: filled with the paths of segments that could not be used (unreadable, of an unknown format);
    ``lost``: with ``{stem: why}`` of the runs files that could not be read; ``columns``: only these columns of
    the segments (the fresh runs files are read whole); ``merge``: see :func:`_read_fresh`."""
    segs, have = [], set()
    for p in _segment_paths(store):
        t = _load_segment(p, columns)
        if t is None:
            if bad is not None and p.exists():
                bad.append(p)
            continue
        v = _valid_rows(t, files)
        segs.append((p, t.num_rows, v))
        have.update(pc.unique(v.column("_file")).to_pylist() if v.num_rows else [])
    fresh = _read_fresh(store, set(files) - have, lost, merge=merge)
    return segs, fresh


def latest_rows(table: Optional[pa.Table]) -> Optional[pa.Table]:
    """``table`` with one row per ``run_id``: the one committed last (the later batch, whose name begins with
    its commit time; a first-layout file, named by its run id, before any batch). The input order is kept for
    the rows kept."""
    if table is None or table.num_rows < 2 or "run_id" not in table.column_names:
        return table
    rid = table.column("run_id")
    if pc.count_distinct(rid).as_py() == table.num_rows:
        return table
    ids = np.asarray(rid.to_pylist(), dtype=object)
    stems = table.column("_file").to_pylist() if "_file" in table.column_names else [""] * table.num_rows
    order = np.lexsort((np.asarray([commit_key(s) for s in stems], dtype=object), ids))
    last = np.ones(order.size, bool)
    sorted_ids = ids[order]
    last[:-1] = sorted_ids[1:] != sorted_ids[:-1]
    keep = np.sort(order[last])
    return table.take(pa.array(keep))


def commit_key(stem: str) -> str:
    """Sorts runs files in commit order: first-layout files (a run id) first, then batches by name."""
    return ("1" if "-" in stem else "0") + stem


def read_runs_table(store, with_file: bool = False, lost: Optional[dict] = None,
                    columns: Optional[tuple] = None) -> tuple[Optional[pa.Table], list]:
    """Every committed run's newest row: the valid part of the index + the runs files it does not cover.

    Returns :func:`fpirhc.runs.tables.combine`'s ``(table, leftovers)``; without ``with_file`` the identity
    columns are dropped (with it, ``_file`` names each row's runs file). ``lost``: filled with ``{stem: why}``
    of the runs files that could not be read (their runs are not in the table: :func:`indexed_rows` may know them).
    ``columns``: only these columns (and the identity ones) of every row (a 100,000-row segment's run ids and
    key columns decode in a few hundredths of a second, its ~150 columns in a few tenths).
    """
    files = scan_runs(store)
    if not files:
        return None, []
    want = None if columns is None else tuple(dict.fromkeys((*columns, *_ID_COLS)))
    segs, fresh = _gather(store, files, lost=lost, columns=want)
    if want is not None:
        fresh = [t.select([c for c in want if c in t.column_names]) for t in fresh]
    table, left = combine([v for _, _, v in segs] + fresh)
    table = latest_rows(table)
    if table is not None:
        drop = [c for c in _ID_COLS if c in table.column_names and not (with_file and c == "_file")]
        table = table.drop_columns(drop)
    left = [t.drop_columns([c for c in _ID_COLS if c in t.column_names and not (with_file and c == "_file")])
            for t in left]
    return table, left


def indexed_rows(store, stem: str) -> list:
    """The runs rows of runs file ``stem`` as the index segments last saw them (for a file now unreadable)."""
    out = []
    for p in _segment_paths(store):
        t = _load_segment(p)
        if t is None:
            continue
        t = t.filter(pc.equal(t.column("_file"), stem))
        out.extend(t.to_pandas().to_dict("records"))
    return list({r["run_id"]: r for r in out}.values())


def _write_segment(store, table: pa.Table) -> Path:
    from .batch import new_batch_name

    dest = Path(store) / INDEX_DIR / f"seg-{new_batch_name()[1:]}.parquet"
    write_file(table.replace_schema_metadata({_META_KEY: b"2"}), dest)
    return dest


def compact(store) -> dict:
    """Bring ``<store>/index/`` up to date (incrementally); returns counts (rows, reused, read, left out, ...).

    A store whose segments already cover every runs file, unchanged, is left as it is (a cached rerun does
    not touch the store). Files all of whose rows are superseded by a newer row of the same run id are
    deleted (runs file first, then its steps and horizons files): the newer result is committed already.
    """
    t0 = time.perf_counter()
    store = Path(store)
    files = scan_runs(store)
    bad: list = []
    # the segments' key columns only (a 100,000-row segment is read whole only if it is merged or rewritten)
    segs, fresh = _gather(store, files, bad, columns=_KEY_COLS, merge=True) if files else ([], [])
    removed = _remove_superseded(store, [v for _, _, v in segs if v.num_rows] + fresh)
    gone = pa.array(sorted(removed), pa.string())

    def live(t):  # t without the rows of the superseded files just removed
        return t.filter(pc.invert(pc.is_in(t.column("_file"), value_set=gone))) if removed else t

    def whole(p):  # segment p's valid, live rows, all columns (None: merged away by a concurrent compaction)
        t = _load_segment(p)
        return None if t is None else live(_valid_rows(t, files))

    if removed:  # their rows leave the index now
        segs = [(p, n, live(v)) for p, n, v in segs]
        fresh = [v for v in (live(t) for t in fresh if t.num_rows) if v.num_rows]  # a table may hold many files
    reused = sum(v.num_rows for _, _, v in segs)
    written_rows = 0
    stale = [(p, n, v) for p, n, v in segs if v.num_rows < n]
    written, merged = None, 0
    left_out = 0
    if fresh:
        table, left = combine(fresh)
        left_out = _n_files(left)
        if table is not None:
            written = _write_segment(store, table)
            written_rows = table.num_rows
            segs.append((written, table.num_rows, table))
    if len(segs) > MAX_SEGMENTS or (stale and len(segs) > 1):
        # merge the smallest segments (and every segment with rows of changed or deleted files) into one
        by_size = sorted(segs, key=lambda s: s[2].num_rows)
        take = by_size[: max(2, len(segs) - MAX_SEGMENTS + 1)]
        take += [s for s in stale if s not in take]
        parts = [v if p == written else whole(p) for p, _, v in take]  # the new segment's v is whole already
        table, _ = combine([t for t in parts if t is not None])
        if table is not None and table.num_rows:
            _write_segment(store, table)
        for p, _, _ in take:
            with contextlib.suppress(OSError):
                p.unlink()
        merged = len(take)
    elif stale:  # a lone segment with dead rows: rewrite it
        p, _, v = stale[0]
        v = whole(p) if v.num_rows else v
        if v is not None and v.num_rows:
            _write_segment(store, v)
        with contextlib.suppress(OSError):
            p.unlink()
        merged = 1
    from .batch import clean_dead_temps

    clean_dead_temps(store)
    for p in bad:  # what they held is read from the runs files (and is in the new segment)
        with contextlib.suppress(OSError):
            p.unlink()
    unchanged = written is None and not merged and not removed and not bad
    return dict(rows=reused + written_rows, reused=reused, read=_n_files(fresh), left_out=left_out,
                merged=merged, removed=len(removed), seconds=time.perf_counter() - t0,
                path=str(store / INDEX_DIR), unchanged=unchanged)


def _remove_superseded(store: Path, tables: list) -> set:
    """Delete the runs files (and their data files) none of whose rows is a run's newest; returns their stems."""
    table, _ = combine(tables)
    if table is None or table.num_rows < 2 or "run_id" not in table.column_names:
        return set()
    newest = latest_rows(table)
    if newest.num_rows == table.num_rows:
        return set()
    live = set(newest.column("_file").to_pylist())
    # a file is dead when every row of it has a newer row that is a result (a failed recompute keeps it)
    failed = set()
    if "status" in newest.column_names:
        st = newest.column("status").to_pylist()
        failed = {r for r, s in zip(newest.column("run_id").to_pylist(), st) if s == "failed"}
    rows_of: dict = {}
    for f, r in zip(table.column("_file").to_pylist(), table.column("run_id").to_pylist()):
        rows_of.setdefault(f, set()).add(r)
    dead = {f for f, rs in rows_of.items() if f not in live and not (rs & failed)}
    for stem in sorted(dead):
        for ds in ("runs", "steps", "horizons"):  # the commit marker first
            with contextlib.suppress(OSError):
                (store / ds / f"{stem}.parquet").unlink()
    return dead


def summary_line(r: dict) -> str:
    """One line describing a :func:`compact` result."""
    left = f", {r['left_out']} left out: columns typed unlike the others, read from their files" if r["left_out"] else ""
    if r.get("unchanged"):
        how = "already up to date"
    else:
        how = f"{r['reused']} already indexed, {r['read']} files read{left}"
        if r.get("merged"):
            how += f", {r['merged']} segments merged"
        if r.get("removed"):
            how += f", {r['removed']} superseded files removed"
    return f"runs index {r['path']}: {r['rows']} runs ({how}) in {r['seconds']:.2f}s"

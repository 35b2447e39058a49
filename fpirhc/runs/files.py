"""Parquet files of the store: encoded in memory, written atomically, read with every page's CRC checked.

:func:`write_tables` writes one or many Arrow tables as one file (a batch data file records each run's own
columns in its metadata, :data:`COLUMNS_KEY`); :func:`read_file` / :func:`parquet_read` read one back;
:func:`check_file` and :func:`unreadable_reason` say why a file is not the one written. Split from
:mod:`fpirhc.runs.tables` (which re-exports these names); nothing here imports the rest of the store.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import time
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["COLUMNS_KEY", "ROW_GROUP_ROWS", "run_columns", "write_tables", "write_file", "parquet_read", "check_file",
           "read_file", "unreadable_reason"]


COLUMNS_KEY = b"fpirhc_columns"
"""File metadata of a batch data file: JSON ``{"sets": [[columns], ...], "runs": {run_id: set index}}``, each
run's own columns (the file's schema is their union)."""
ROW_GROUP_ROWS = 8192
"""Rows per row group of a batch data file: a reader of one run decodes at most about this many rows."""


def _encode(tables: list, own: Optional[dict] = None) -> bytes:
    """Parquet bytes of ``tables`` (schemas unified) concatenated, page checksums on.

    Several tables (one run each, with a run_id column): sorted by run id, so that each row group's run_id
    statistics let a reader skip the groups of other runs, in row groups of about :data:`ROW_GROUP_ROWS` rows; the
    file's metadata records each run's own columns (:data:`COLUMNS_KEY`), so that a reader gives a run back with
    its columns only. ``own``: that record, given (one table already sorted: :func:`batch_table`)."""
    meta = None
    if own is not None:
        sets, runs = {}, {}
        for rid, names in own.items():
            runs[rid] = sets.setdefault(tuple(names), len(sets))
        import json
        meta = {COLUMNS_KEY: json.dumps({"sets": [list(c) for c in sets], "runs": runs}).encode()}
    elif len(tables) > 1 and all("run_id" in t.column_names for t in tables):
        import json

        keyed = [(t.column("run_id")[0].as_py() if t.num_rows else "", t) for t in tables]
        keyed.sort(key=lambda x: x[0])
        tables = [t for _, t in keyed]
        sets, runs = {}, {}
        for rid, t in keyed:
            if rid:
                runs[rid] = sets.setdefault(tuple(t.column_names), len(sets))
        meta = {COLUMNS_KEY: json.dumps({"sets": [list(c) for c in sets], "runs": runs}).encode()}
    if len(tables) == 1:
        table = tables[0]
    else:
        tables = [_nulls_untyped(t) for t in tables]
        schema = pa.unify_schemas([t.schema for t in tables], promote_options="permissive")
        table = pa.concat_tables([t if t.schema == schema else _conform(t, schema) for t in tables])
    if meta:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **meta})
    buf = pa.BufferOutputStream()
    # dictionary pages for the text columns only: a float column's values hardly repeat, and encoding them against
    # a dictionary first made writing 3.5x slower and the file 20% larger (300 short runs' steps and horizons)
    text = [f.name for f in table.schema if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)]
    pq.write_table(table, buf, row_group_size=max(1, ROW_GROUP_ROWS), write_page_checksum=True,
                   use_dictionary=text or False)
    return buf.getvalue().to_pybytes()


def run_columns(metadata) -> Optional[dict]:
    """``{run_id: [its own columns]}`` from a batch data file's schema metadata (None: not recorded)."""
    import json

    raw = (metadata or {}).get(COLUMNS_KEY)
    if not raw:
        return None
    d = json.loads(raw)
    sets = d.get("sets", [])
    return {rid: sets[i] for rid, i in d.get("runs", {}).items()}


def _conform(t: pa.Table, schema: pa.Schema) -> pa.Table:
    """``t`` with ``schema``'s columns in its order (missing ones null), each cast to the schema's type."""
    cols = []
    for f in schema:
        if f.name in t.column_names:
            c = t.column(f.name)
            cols.append(c if c.type == f.type else c.cast(f.type))
        else:
            cols.append(pa.nulls(t.num_rows, f.type))
    return pa.Table.from_arrays(cols, schema=schema)


def write_tables(tables: list, dest: Path, delay: float = 0.0, own: Optional[dict] = None) -> tuple[str, int]:
    """Write ``tables`` (one row group each) to ``dest`` atomically; ``(sha256 hex, size)`` of the bytes.

    The file is encoded in memory, written under a hidden temp name (``.<name>.<pid>.tmp``), fsynced and
    :func:`os.replace`-d into place. ``delay`` (test-only): pause after the first half of the bytes.
    """
    data = _encode(list(tables), own)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".{dest.name}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as f:
            if delay > 0 and sum(t.num_rows for t in tables) > 1:  # a half-written file sits under its temp name
                f.write(data[: len(data) // 2])
                f.flush()
                os.fsync(f.fileno())
                time.sleep(delay)
                f.write(data[len(data) // 2:])
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return hashlib.sha256(data).hexdigest(), len(data)


def write_file(table: pa.Table, dest: Path, delay: float = 0.0) -> tuple[str, int]:
    """:func:`write_tables` of one table."""
    return write_tables([table], dest, delay)


THREADED_BYTES = 4 << 20
"""A Parquet file larger than this is decoded by pyarrow's threads (an index segment of many runs); smaller ones
(a batch, a run) faster without."""


def parquet_read(data, columns=None) -> pa.Table:
    """Decode Parquet bytes (or a buffer) with every page's CRC checked (a flipped bit fails the read);
    ``columns``: only those of them the file has (the others are not asked for)."""
    f = pq.ParquetFile(pa.BufferReader(data), page_checksum_verification=True)
    if columns is not None:
        have = set(f.schema_arrow.names)
        columns = [c for c in columns if c in have]
    return f.read(columns=columns, use_threads=len(data) > THREADED_BYTES)


def _file_bytes(path: Path) -> tuple:
    """``(bytes, '')`` of a file, or ``(None, why not)``: 'missing' or 'unreadable (...)'."""
    try:
        with open(path, "rb") as f:
            return f.read(), ""
    except FileNotFoundError:
        return None, "missing"
    except OSError as e:
        return None, f"unreadable ({type(e).__name__}: {e})"


def check_file(path: Path, sha256: Optional[str] = None, size=None) -> str:
    """Why the file is not the one written ('' if it verifies).

    With the recorded ``sha256`` (and ``size``) the bytes are hashed; without them (rows written before
    checksums were recorded) the whole file is decoded instead.
    """
    data, why = _file_bytes(path)
    if why:
        return why
    if isinstance(sha256, str) and sha256:
        if size is not None and not (isinstance(size, float) and np.isnan(size)) and len(data) != int(size):
            kind = "truncated" if len(data) < int(size) else "damaged"
            return f"{kind} ({len(data)} of {int(size)} bytes)"
        if hashlib.sha256(data).hexdigest() != sha256:
            return "damaged (checksum)"
        return ""
    try:
        parquet_read(data)
    except Exception as e:  # noqa: BLE001
        return f"unreadable ({type(e).__name__}: {_first_line(e)})"
    return ""


def _first_line(e) -> str:
    s = str(e).strip()
    return s.splitlines()[0][:120] if s else ""


def read_file(path: Path, stacklevel: int = 4, warn: bool = True,
              columns=None) -> tuple[Optional[pa.Table], Optional[os.stat_result]]:
    """``(table, stat)`` of one Parquet file (stat of the very file read), or ``(None, None)`` with a warning.

    Every page's CRC is checked. ``warn=False``: a missing file raises FileNotFoundError, any other failure
    gives ``(None, None)`` silently (the caller says what it means).
    """
    try:
        with open(path, "rb") as f:
            st = os.fstat(f.fileno())
            data = f.read()
        # one small file: a buffer and no threads is ~2x faster than pq.read_table(path)
        return parquet_read(data, columns), st
    except FileNotFoundError:
        if not warn:
            raise
        warnings.warn(f"fpirhc.store: skipping missing file {path}", stacklevel=stacklevel)
        return None, None
    except Exception as e:  # noqa: BLE001 - any unreadable file is skipped, named
        if warn:
            warnings.warn(f"fpirhc.store: skipping unreadable file {path}: {type(e).__name__}: {e}",
                          stacklevel=stacklevel)
        return None, None


def _nulls_untyped(table: pa.Table) -> pa.Table:
    """Columns that are entirely null become type null (a None runs value is written as a null string)."""
    if table.num_rows == 0:
        return table
    for i, f in enumerate(table.schema):
        if f.type != pa.null() and table.column(i).null_count == table.num_rows:
            table = table.set_column(i, pa.field(f.name, pa.null()), pa.nulls(table.num_rows))
    return table


def unreadable_reason(path: Path) -> str:
    """Why the Parquet file ``path`` cannot be read in full, every page's CRC checked ('' if it can)."""
    data, why = _file_bytes(path)
    if why:
        return why
    try:
        parquet_read(data)
    except Exception as e:  # noqa: BLE001 - any reason counts: truncated, damaged
        return f"{type(e).__name__}: {_first_line(e)}"
    return ""

"""Arrow tables of the store: rows and Result tables to Arrow, files back to one table, filters.

Used by :mod:`fpirhc.runs.store` (writing, steps/horizons readers) and :mod:`fpirhc.runs.index` (the runs
table). Reading combines many small tables into one in Arrow (schemas unified, missing columns null, ints
promoted to floats where runs differ), then converts to pandas once; a table whose columns cannot be
unified with the others (a value typed differently) is converted on its own and concatenated in pandas.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import difflib
import hashlib
import os
import time
import warnings
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

__all__ = ["row_table", "data_table", "write_file", "check_file", "read_file", "read_dataset", "combine", "to_frame", "filter_frame", "check_columns",
           "push_down", "RUN_FIRST", "RUN_LAST"]

RUN_FIRST = ["run_id", "status", "error"]
RUN_LAST = ["started", "finished", "pid", "host", "version", "git_commit", "code", "overrides", "steps_sha256",
            "steps_bytes", "horizons_sha256", "horizons_bytes", "traceback"]
_LIST_COLUMNS = ("F_opt", "lambda_opt", "eigenvalues")


# --------------------------------------------------------------------------------------------- writing
def data_table(df: pd.DataFrame, rid: str) -> pa.Table:
    """A Result table as Arrow with a leading run_id column; object columns of arrays become list<double>."""
    df = df.drop(columns=["run_id"], errors="ignore")
    df.insert(0, "run_id", pd.Series([rid] * len(df), index=df.index, dtype="str"))
    fields, arrays = [], []
    for c in df.columns:
        s = df[c]
        if s.dtype == object:
            non_null = [v for v in s if v is not None and not (isinstance(v, float) and np.isnan(v))]
            if non_null and all(isinstance(v, (np.ndarray, list, tuple)) for v in non_null):
                arr = pa.array([None if v is None else np.asarray(v, float) for v in s], type=pa.list_(pa.float64()))
                arrays.append(arr)
                fields.append(pa.field(str(c), arr.type))
                continue
            if not len(s):
                typ = pa.list_(pa.float64()) if c in _LIST_COLUMNS else \
                    (pa.string() if c in ("opt_status", "run_id") else pa.float64())
                arrays.append(pa.array([], type=typ))
                fields.append(pa.field(str(c), typ))
                continue
        arr = pa.Array.from_pandas(s)
        arrays.append(arr)
        fields.append(pa.field(str(c), arr.type))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def row_table(row: dict) -> pa.Table:
    """One runs row as a one-row Arrow table (lists -> list<double>, times -> timestamp[us, UTC])."""
    cols = {}
    for k, v in row.items():
        if isinstance(v, (list, tuple, np.ndarray)):
            cols[k] = pa.array([np.asarray(v, float)], type=pa.list_(pa.float64()))
        elif isinstance(v, (pd.Timestamp, _dt.datetime)):
            cols[k] = pa.array([pd.Timestamp(v).to_pydatetime()], type=pa.timestamp("us", tz="UTC"))
        elif isinstance(v, bool) or isinstance(v, np.bool_):
            cols[k] = pa.array([bool(v)], type=pa.bool_())
        elif isinstance(v, (int, np.integer)):
            cols[k] = pa.array([int(v)], type=pa.int64())
        elif isinstance(v, (float, np.floating)):
            cols[k] = pa.array([float(v)], type=pa.float64())
        elif v is None:
            cols[k] = pa.array([None], type=pa.string())
        else:
            cols[k] = pa.array([str(v)], type=pa.string())
    return pa.table(cols)


def write_file(table: pa.Table, dest: Path, delay: float = 0.0) -> tuple[str, int]:
    """Write ``table`` to ``dest`` atomically; returns ``(sha256 hex, size)`` of the bytes written.

    The file is encoded in memory, written under a hidden temp name (``.<name>.<pid>.tmp``), fsynced and
    :func:`os.replace`-d into place. ``delay`` (test-only): pause after the first half of the bytes.
    """
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf)
    data = buf.getvalue().to_pybytes()
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".{dest.name}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as f:
            if delay > 0 and table.num_rows > 1:  # a half-written file (no footer) sits under its temp name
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


def check_file(path: Path, sha256: Optional[str] = None, size=None) -> str:
    """Why the file is not the one written ('' if it verifies).

    With the recorded ``sha256`` (and ``size``) the bytes are hashed; without them (rows written before
    checksums were recorded) the whole file is decoded instead.
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        return "missing"
    except OSError as e:
        return f"unreadable ({type(e).__name__}: {e})"
    if isinstance(sha256, str) and sha256:
        if size is not None and not (isinstance(size, float) and np.isnan(size)) and len(data) != int(size):
            kind = "truncated" if len(data) < int(size) else "damaged"
            return f"{kind} ({len(data)} of {int(size)} bytes)"
        if hashlib.sha256(data).hexdigest() != sha256:
            return "damaged (checksum)"
        return ""
    try:
        pq.ParquetFile(pa.BufferReader(data)).read(use_threads=False)
    except Exception as e:  # noqa: BLE001
        return f"unreadable ({type(e).__name__}: {_first_line(e)})"
    return ""


def _first_line(e) -> str:
    s = str(e).strip()
    return s.splitlines()[0][:120] if s else ""


# --------------------------------------------------------------------------------------------- reading
def read_file(path: Path, stacklevel: int = 4) -> tuple[Optional[pa.Table], Optional[os.stat_result]]:
    """``(table, stat)`` of one Parquet file (stat of the very file read), or ``(None, None)`` with a warning."""
    try:
        with open(path, "rb") as f:
            st = os.fstat(f.fileno())
            data = f.read()
        # one small file: a buffer and no threads is ~2x faster than pq.read_table(path)
        return pq.ParquetFile(pa.BufferReader(data)).read(use_threads=False), st
    except Exception as e:  # noqa: BLE001 - any unreadable file is skipped, named
        warnings.warn(f"fpirhc.store: skipping unreadable file {path}: {type(e).__name__}: {e}", stacklevel=stacklevel)
        return None, None


def _nulls_untyped(table: pa.Table) -> pa.Table:
    """Columns that are entirely null become type null (a None runs value is written as a null string)."""
    if table.num_rows == 0:
        return table
    for i, f in enumerate(table.schema):
        if f.type != pa.null() and table.column(i).null_count == table.num_rows:
            table = table.set_column(i, pa.field(f.name, pa.null()), pa.nulls(table.num_rows))
    return table


def combine(tables: Iterable[pa.Table]) -> tuple[Optional[pa.Table], list]:
    """Concatenate tables into one (schemas unified, permissive promotion); ``(table, leftovers)``.

    Tables are grouped by schema; a group whose schema does not unify with the rest is left over (the
    caller converts it separately). Zero-row tables only contribute when every table is empty.
    """
    tables = [t for t in tables if t is not None]
    nonempty = [t for t in tables if t.num_rows]
    tables = nonempty or tables[:1]
    tables = [_nulls_untyped(t) for t in tables]
    groups: dict = {}
    for t in tables:
        groups.setdefault(t.schema, []).append(t)
    schema, keep, left = None, [], []
    for s, ts in groups.items():
        try:
            schema = s if schema is None else pa.unify_schemas([schema, s], promote_options="permissive")
        except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
            left.extend(ts)
            continue
        keep.extend(ts)
    if not keep:
        return None, left
    try:
        return pa.concat_tables(keep, promote_options="permissive"), left
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        return keep[0], left + keep[1:]


def to_frame(table: Optional[pa.Table], leftovers: list = ()) -> pd.DataFrame:
    """pandas from :func:`combine`'s result: list<double> cells become tuples only in runs tables."""
    frames = [t.to_pandas() for t in ([table] if table is not None else []) + list(leftovers)]
    if not frames:
        return pd.DataFrame()
    return frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True, sort=False)


def runs_frame(table: Optional[pa.Table], leftovers: list = ()) -> pd.DataFrame:
    """The runs table as pandas: list columns as tuples of floats, columns in the store's order."""
    out = to_frame(table, leftovers)
    if not len(out.columns):
        return pd.DataFrame({c: pd.Series(dtype="object") for c in RUN_FIRST})
    lists = {f.name for t in ([table] if table is not None else []) + list(leftovers) for f in t.schema
             if pa.types.is_list(f.type) or pa.types.is_large_list(f.type)}
    for c in out.columns:
        if c in lists:
            out[c] = [tuple(float(x) for x in v) if isinstance(v, np.ndarray) else v for v in out[c]]
    order = [c for c in RUN_FIRST if c in out] + \
            [c for c in out.columns if c not in RUN_FIRST and c not in RUN_LAST] + \
            [c for c in RUN_LAST if c in out]
    return out[order]


# --------------------------------------------------------------------------------------------- filters
def check_columns(columns, filters: dict, empty: bool):
    """KeyError (with a did-you-mean) for a filter on a column that no run has (unless no runs at all)."""
    if empty:
        return
    for key in filters:
        if key not in columns:
            near = difflib.get_close_matches(key, [str(c) for c in columns], n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise KeyError(f"no runs column {key!r}{hint}; dotted names go in where={{...}}")


def push_down(table: pa.Table, filters: dict) -> pa.Table:
    """Apply the scalar / list-of-scalars filters in Arrow (exactness: :func:`filter_frame` runs after)."""
    mask = None
    for key, value in filters.items():
        if key not in table.column_names or isinstance(value, tuple):
            continue
        col = table.column(key)
        if pa.types.is_list(col.type) or pa.types.is_null(col.type):
            continue
        try:
            if isinstance(value, (list, set, frozenset, np.ndarray)) and not isinstance(value, str):
                values = list(value)
                if any(isinstance(v, (list, tuple, dict)) for v in values):
                    continue
                m = pc.is_in(col, value_set=pa.array(values).cast(col.type))
            else:
                m = pc.equal(col, pa.scalar(value).cast(col.type))
        except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError, TypeError, ValueError):
            continue  # types Arrow will not compare exactly: pandas does it
        m = pc.fill_null(m, False)
        mask = m if mask is None else pc.and_(mask, m)
    return table if mask is None else table.filter(mask)


def filter_frame(df: pd.DataFrame, filters: dict) -> pd.DataFrame:
    """``column=value`` / ``column=[values]`` / ``column=(tuple)`` filters on a runs DataFrame."""
    check_columns(df.columns, filters, not len(df))
    for key, value in filters.items():
        if key not in df.columns:
            return df
        col = df[key]
        if isinstance(value, (list, set, frozenset, np.ndarray)) and not isinstance(value, str):
            mask = col.isin(list(value))
        elif isinstance(value, tuple):
            mask = col.map(lambda v, t=tuple(float(x) for x in value): v == t)
        else:
            mask = col == value
        df = df[mask.fillna(False).astype(bool)]
    return df


def read_dataset(paths: list, stacklevel: int) -> Optional[pd.DataFrame]:
    """Steps or horizons files as one DataFrame, in the order given, through ``pyarrow.dataset``.

    Footers first (an unreadable file is skipped with a warning, an empty table only counts if all are
    empty), schemas unified (missing columns null), then one multi-threaded scan filtered on ``run_id``.
    Files whose columns do not unify with the others are read on their own and concatenated in pandas.
    """
    import pyarrow.dataset as pads

    metas = []
    for p in paths:
        try:
            metas.append((p, pq.read_metadata(p)))
        except Exception as e:  # noqa: BLE001
            warnings.warn(f"fpirhc.store: skipping unreadable file {p}: {type(e).__name__}: {e}", stacklevel=stacklevel)
    if not metas:
        return None
    use = [(p, m) for p, m in metas if m.num_rows] or metas[:1]
    schemas = {}
    for p, m in use:
        schemas.setdefault(m.schema.to_arrow_schema().remove_metadata(), []).append(p)
    schema, keep, left = None, [], []
    for s, ps in schemas.items():
        try:
            schema = s if schema is None else pa.unify_schemas([schema, s], promote_options="permissive")
            keep.extend(ps)
        except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
            left.extend(ps)
    order = {str(p): i for i, (p, _) in enumerate(use)}
    keep.sort(key=lambda p: order[str(p)])
    ids = [p.stem for p in keep]
    try:
        table = pads.dataset([str(p) for p in keep], schema=schema, format="parquet").to_table(
            filter=pads.field("run_id").isin(ids))
        pos = pc.index_in(table.column("run_id"), value_set=pa.array(ids, pa.string()))
        table = table.take(pc.sort_indices(pos))  # stable: each run's rows keep their order
    except Exception as e:  # noqa: BLE001 - a file changed under the scan: read them one by one
        left, table = list(keep) + left, None
        if not left:
            raise e
    frames = [table.to_pandas()] if table is not None else []
    for p in sorted(left, key=lambda p: order[str(p)]):
        t, _ = read_file(p, stacklevel=stacklevel + 1)
        if t is not None:
            frames.append(t.to_pandas())
    if not frames:
        return None
    return frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True, sort=False)

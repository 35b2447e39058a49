"""Arrow tables of the store: rows and Result tables to Arrow, files back to one table, filters.

Used by :mod:`fpirhc.runs.store` (writing, steps/horizons readers) and :mod:`fpirhc.runs.index` (the runs
table); the files themselves are :mod:`fpirhc.runs.files`' (re-exported here). Reading combines many small tables into one in Arrow (schemas unified, missing columns null, ints
promoted to floats where runs differ), then converts to pandas once; a table whose columns cannot be
unified with the others (a value typed differently) is converted on its own and concatenated in pandas.
"""
from __future__ import annotations

import datetime as _dt
import warnings
from itertools import islice
from typing import Iterable, Optional

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from .files import (COLUMNS_KEY, ROW_GROUP_ROWS, _conform, _file_bytes, _first_line, _nulls_untyped,  # noqa: F401
                    check_file, parquet_read, read_file, run_columns, unreadable_reason, write_file, write_tables)

__all__ = ["row_table", "rows_table", "data_table", "columns_table", "write_file", "write_tables", "parquet_read", "check_file", "read_file", "combine", "merged", "runs_frame", "RUN_FIRST", "RUN_LAST"]

RUN_FIRST = ["run_id", "status", "error"]
RUN_LAST = ["record", "record_every", "loop_seconds", "started", "finished", "pid", "host", "version", "git_commit", "code",
            "overrides", "batch", "steps_sha256", "steps_bytes", "steps_check", "horizons_sha256", "horizons_bytes",
            "horizons_check", "traceback", "row_check"]
_LIST_COLUMNS = ("F_opt", "lambda_opt", "eigenvalues")


# --------------------------------------------------------------------------------------------- writing
def columns_table(cols: dict, rid: str) -> pa.Table:
    """A Result table given as ``{column: array}`` as Arrow, with a leading run_id column.

    2-D arrays and sequences of 1-D arrays become list<double> (one list a row); object arrays of strings
    become strings; numeric arrays are taken as they are. No pandas involved.
    """
    n = len(next(iter(cols.values()))) if cols else 0
    names, arrays = ["run_id"], [pa.array([rid] * n, pa.string())]
    for c, v in cols.items():
        if c == "run_id":
            continue
        if isinstance(v, np.ndarray) and v.ndim == 2:
            flat = np.ascontiguousarray(v, dtype=float).reshape(-1)
            offsets = pa.array(np.arange(n + 1, dtype=np.int32) * v.shape[1])
            arr = pa.ListArray.from_arrays(offsets, pa.array(flat, pa.float64()))
        elif isinstance(v, list) or (isinstance(v, np.ndarray) and v.dtype == object and n and
                                     isinstance(v[0], np.ndarray)):
            arr = pa.array([None if x is None else np.asarray(x, float) for x in v], type=pa.list_(pa.float64()))
        elif isinstance(v, np.ndarray) and v.dtype == object:
            arr = pa.array([None if x is None else str(x) for x in v], type=pa.string())
        else:
            arr = pa.array(np.asarray(v))
        names.append(str(c))
        arrays.append(arr)
    return pa.Table.from_arrays(arrays, names=names)


def _list_array(parts: list) -> pa.Array:
    """One list<double> array of the rows of ``parts`` (each a 2-D array, or a sequence of 1-D arrays)."""
    if all(isinstance(v, np.ndarray) and v.ndim == 2 for v in parts) and len({v.shape[1] for v in parts}) == 1:
        w = parts[0].shape[1]
        flat = np.concatenate([np.ascontiguousarray(v, dtype=float).reshape(-1) for v in parts])
        n = sum(v.shape[0] for v in parts)
        return pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * w), pa.array(flat, pa.float64()))
    rows = [np.asarray(x, float) for v in parts for x in v]
    lens = np.fromiter((r.size for r in rows), np.int64, len(rows))
    offsets = np.zeros(len(rows) + 1, np.int32)
    np.cumsum(lens, out=offsets[1:])
    flat = np.concatenate(rows) if rows else np.zeros(0)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, pa.float64()))


def batch_table(parts: list) -> tuple:
    """The tables of many runs (``[(run_id, {column: array})]``) as one Arrow table sorted by run id, built
    column by column (no per-run table); ``(table, {run_id: its columns})``. Runs with other columns than the
    rest are built apart and the parts concatenated with their columns unified (missing: null)."""
    groups: dict = {}
    for rid, cols in parts:
        groups.setdefault(tuple(c for c in cols if c != "run_id"), []).append((rid, cols))
    tables, own = [], {}
    for names, members in groups.items():
        members.sort(key=lambda m: m[0])
        counts = [len(next(iter(c.values()))) if c else 0 for _, c in members]
        rids = [rid for rid, _ in members]
        arrays = [pa.array(np.repeat(np.array(rids, dtype=object), counts).tolist() if rids else [], pa.string())]
        for c in names:
            vals = [m[1][c] for m in members]
            first = vals[0]
            if (isinstance(first, np.ndarray) and first.ndim == 2) or isinstance(first, list) or \
                    (isinstance(first, np.ndarray) and first.dtype == object and len(first) and
                     isinstance(first[0], np.ndarray)):
                arrays.append(_list_array(vals))
            elif isinstance(first, np.ndarray) and first.dtype == object:
                arrays.append(pa.array([None if x is None else str(x) for v in vals for x in v], pa.string()))
            else:
                arrays.append(pa.array(np.concatenate([np.asarray(v) for v in vals])))
        tables.append(pa.Table.from_arrays(arrays, names=["run_id", *names]))
        own.update({rid: ["run_id", *names] for rid in rids})
    if len(tables) == 1:
        return tables[0], own
    schema = pa.unify_schemas([t.schema for t in tables], promote_options="permissive")
    table = pa.concat_tables([t if t.schema == schema else _conform(t, schema) for t in tables])
    return table.take(pc.sort_indices(table.column("run_id"))), own


def data_table(df, rid: str) -> pa.Table:
    """A Result table as Arrow with a leading run_id column; object columns of arrays become list<double>.

    ``df``: a DataFrame, or a dict of columns (:func:`columns_table`)."""
    if isinstance(df, dict):
        return columns_table(df, rid)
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


def rows_table(rows: list) -> pa.Table:
    """Runs rows (dicts) as one Arrow table, typed per column as :func:`row_table` types one row.

    A column's type comes from its non-null values: any list -> list<double>, times -> timestamp[us, UTC],
    all bools -> bool, all ints -> int64, ints and floats -> float64, anything else -> string; a column that is
    null in every row is a null string. Keys missing in a row are null there.
    """
    keys: dict = {}
    for r in rows:
        for k in r:
            keys.setdefault(k, None)
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        cols[k] = _column(vals)
    return pa.table(cols)


_INTS = (int, np.int64, np.int32, np.int16, np.int8, np.uint64, np.uint32, np.uint16, np.uint8)
_FLOATS = (float, np.float64, np.float32)


def _column(vals: list) -> pa.Array:
    kinds = {type(v) for v in vals}
    kinds.discard(type(None))
    if not kinds:
        return pa.array(vals, type=pa.string())
    if kinds == {float}:
        return pa.array(vals, type=pa.float64())
    if kinds == {str}:
        return pa.array(vals, type=pa.string())
    if any(issubclass(k, (list, tuple, np.ndarray)) for k in kinds):
        return pa.array([None if v is None else np.asarray(v, float) for v in vals], type=pa.list_(pa.float64()))
    if all(issubclass(k, (pd.Timestamp, _dt.datetime)) for k in kinds):
        return pa.array([None if v is None else pd.Timestamp(v).to_pydatetime() for v in vals],
                        type=pa.timestamp("us", tz="UTC"))
    if all(issubclass(k, (bool, np.bool_)) for k in kinds):
        return pa.array([None if v is None else bool(v) for v in vals], type=pa.bool_())
    if all(k in _INTS for k in kinds):
        return pa.array([None if v is None else int(v) for v in vals], type=pa.int64())
    if all(k in _INTS or k in _FLOATS for k in kinds):
        return pa.array([None if v is None else float(v) for v in vals], type=pa.float64())
    return pa.array([None if v is None else str(v) for v in vals], type=pa.string())


# --------------------------------------------------------------------------------------------- reading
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


def merged(tables: list) -> list:
    """``tables`` with each run of consecutive nonempty tables of one schema (all-null columns typed null, as
    :func:`~fpirhc.runs.tables.combine` groups them) made one table of one chunk per column. ``combine`` makes
    the same table of either list (it concatenates each schema's tables in their order); a table per runs file
    costs Arrow ~1.5 KB per column (the 1,278 batches of 157 columns of a 100,000-job summary sweep: a compaction
    peaked at 795 MB, 488 MB merged), the rows far less."""
    out, run = [], []

    def flush():
        if run:
            out.append(run[0] if len(run) == 1 else pa.concat_tables(run).combine_chunks())
            run.clear()
    for t in tables:
        if t.num_rows:
            t = _nulls_untyped(t)
            if run and not t.schema.equals(run[0].schema, check_metadata=True):
                flush()
            run.append(t)
        else:
            flush()
            out.append(t)
    flush()
    return out


def _is_list(t) -> bool:
    return pa.types.is_list(t) or pa.types.is_large_list(t)


def _tuples(col) -> list:
    """A list column as a Python list of tuples of floats (None for a null cell), converted in Arrow: a list of
    numbers per cell flattened once, not one ndarray per cell turned into a tuple element by element."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if isinstance(arr, pa.ChunkedArray):  # no chunks: no rows
        return []
    inner = arr.type.value_type
    if not (pa.types.is_floating(inner) or pa.types.is_integer(inner)):
        return [None if v is None else tuple(float(x) for x in v) for v in arr.to_pylist()]
    flat = pc.list_flatten(arr).cast(pa.float64()).to_numpy(zero_copy_only=False).tolist()
    lens = pc.list_value_length(arr).fill_null(0).to_numpy(zero_copy_only=False)
    nulls = arr.null_count
    if len(lens) and not nulls and (lens == lens[0]).all() and lens[0] > 0:
        it = iter(flat)
        return list(zip(*[it] * int(lens[0])))
    it = iter(flat)
    out = [tuple(islice(it, int(n))) for n in lens]
    if nulls:
        for i in np.flatnonzero(np.asarray(arr.is_null().to_numpy(zero_copy_only=False), dtype=bool)):
            out[i] = None
    return out


def _runs_part(t: pa.Table) -> pd.DataFrame:
    """One runs table as pandas, its list columns as tuples (:func:`_tuples`), its columns in its order."""
    lists = [f.name for f in t.schema if _is_list(f.type)]
    if not lists:
        return t.to_pandas()
    df = t.drop_columns(lists).to_pandas() if len(lists) < t.num_columns else pd.DataFrame(index=range(t.num_rows))
    for name in lists:
        df.insert(t.column_names.index(name), name, pd.Series(_tuples(t.column(name)), index=df.index, dtype=object))
    return df


def runs_frame(table: Optional[pa.Table], leftovers: list = (), sort: bool = False) -> pd.DataFrame:
    """The runs table as pandas: list columns as tuples of floats, columns in the store's order; with ``sort``, the
    rows ordered by run id (stable; sorted in Arrow before the conversion when there is one table)."""
    parts = ([table] if table is not None else []) + list(leftovers)
    if sort and len(parts) == 1 and "run_id" in parts[0].column_names and parts[0].num_rows > 1:
        parts = [parts[0].take(pc.sort_indices(parts[0], sort_keys=[("run_id", "ascending")]))]
        sort = False
    frames = [_runs_part(t) for t in parts]
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype="object") for c in RUN_FIRST})
    out = frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True, sort=False)
    if not len(out.columns):
        return pd.DataFrame({c: pd.Series(dtype="object") for c in RUN_FIRST})
    if sort and "run_id" in out.columns:
        out = out.sort_values(["run_id"], kind="stable").reset_index(drop=True)
    order = [c for c in RUN_FIRST if c in out] + \
            [c for c in out.columns if c not in RUN_FIRST and c not in RUN_LAST] + \
            [c for c in RUN_LAST if c in out]
    return out if order == list(out.columns) else out[order]


def _drop_damaged(t: pa.Table, want: dict, path, stacklevel: int) -> pa.Table:
    """``t`` without the rows of the runs whose slice does not match its recorded checksum (warned, named)."""
    if not want:
        return t
    from .checksums import slice_checks

    have = slice_checks(t)
    bad = sorted(r for r, c in want.items() if have.get(r, 0) != c)
    if not bad:
        return t
    warnings.warn(f"fpirhc.store: leaving out the rows of run(s) {', '.join(bad)} in {path}: they do not match "
                  f"their checksum (damaged; python -m fpirhc.store verify --repair)", stacklevel=stacklevel)
    return t.filter(pc.invert(pc.is_in(t.column("run_id"), value_set=pa.array(bad, pa.string()))))


def read_runs_data(by_file: dict, stacklevel: int, order: Optional[list] = None,
                   checks: Optional[dict] = None) -> Optional[pd.DataFrame]:
    """The rows of the runs ``{file: [run ids]}`` from steps or horizons files, as one DataFrame.

    Runs come out in ``order`` (else files in insertion order, runs in each file's list order), each run's rows
    in their stored order. A file is read only for its listed runs: its other row groups (one a run) are
    skipped by their run_id statistics. Schemas are unified (missing columns null); a file whose columns do
    not unify with the others is converted on its own and concatenated in pandas; an unreadable file is
    skipped with a warning. ``checks``: ``{run id: its slice's checksum}`` (:mod:`fpirhc.runs.checksums`); a run
    whose rows do not match it is left out with a warning naming it (its numbers are not the ones written).
    """
    import pyarrow.dataset as pads

    tables = []
    wanted: dict = {}
    for p, ids in by_file.items():
        try:
            frag = pads.dataset(str(p), format="parquet")
            own = run_columns(frag.schema.metadata)
            if own:
                for r in ids:
                    wanted.update(dict.fromkeys(own.get(r, frag.schema.names)))
            else:
                wanted.update(dict.fromkeys(frag.schema.names))
            t = frag.to_table(filter=pads.field("run_id").isin(list(ids)))
        except Exception as e:  # noqa: BLE001 - any unreadable file is skipped, named
            warnings.warn(f"fpirhc.store: skipping unreadable file {p}: {type(e).__name__}: {e}", stacklevel=stacklevel)
            continue
        if len(ids) > 1:
            pos = pc.index_in(t.column("run_id"), value_set=pa.array(list(ids), pa.string()))
            t = t.take(pc.sort_indices(pos))  # stable: each run's rows keep their order
        if checks:
            t = _drop_damaged(t, {r: checks[r] for r in ids if r in checks}, p, stacklevel + 1)
        tables.append(t.replace_schema_metadata(None))
    if not tables:
        return None
    nonempty = [t for t in tables if t.num_rows] or tables[:1]
    nonempty = [_nulls_untyped(t) for t in nonempty]
    try:
        schema = pa.unify_schemas([t.schema.remove_metadata() for t in nonempty], promote_options="permissive")
        table = pa.concat_tables([_conform(t, schema) for t in nonempty])
        if order:
            pos = pc.index_in(table.column("run_id"), value_set=pa.array(list(order), pa.string()))
            table = table.take(pc.sort_indices(pos))  # stable: each run's rows keep their order
        out = table.to_pandas()
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        out = pd.concat([t.to_pandas() for t in nonempty], ignore_index=True, sort=False)
    return out[[c for c in out.columns if c in wanted]]

"""Checksums of the store's own values: one per runs row, one per run's slice of a steps or horizons file.

A data file's SHA-256 (recorded in its runs rows) says whether the file's bytes are the ones written; Parquet's
page CRCs say whether a page decodes to what was encoded. Neither covers a runs row itself once it has been
copied (into an index segment) or rewritten by anything but the writer, and neither says which run of a damaged
batch is still intact. So :func:`fpirhc.runs.batch.write_batch` stores, in every runs row,

- ``row_check``: a 64-bit checksum of the row's own values (every column but ``row_check`` and the index's
  file-identity columns ``_file*``), and
- ``steps_check`` / ``horizons_check``: the same over the run's rows of its steps / horizons file, in order.

The checksum is computed column by column in numpy (no Python loop over rows): each value is reduced to
64 bits (numbers and booleans as the bits of their float64 value, -0.0 as 0.0 and every NaN as one NaN, so that
an int column promoted to float by a merge keeps its checksum; times in microseconds; strings and list<double>
cells by their bytes or values and positions), mixed with its column's name by the splitmix64 finalizer, and
summed (mod 2^64) over the row's columns. A null contributes nothing, so a column missing from one file and null
in another gives the same checksum. A slice's checksum sums its rows' checksums, each mixed with its position.
It is a checksum against accidents (a flipped value, a mangled copy), not a signature: anyone can recompute it.
"""
from __future__ import annotations

import functools
import hashlib
from typing import Optional

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

__all__ = ["row_checks", "slice_checks", "ROW_CHECK", "SKIP_COLUMNS", "check_rows"]

ROW_CHECK = "row_check"
"""The runs column holding each row's checksum (int64: the 64 bits, signed)."""
SKIP_COLUMNS = frozenset({ROW_CHECK, "_file", "_file_ino", "_file_mtime_ns", "_file_size"})
"""Columns a row's checksum does not cover: itself and the index's record of the file a row was read from."""

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_NAN = np.float64("nan").view(np.uint64)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finalizer, elementwise on uint64 (wrapping)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


@functools.lru_cache(maxsize=4096)
def _name_key(name: str) -> np.uint64:
    return np.uint64(int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little"))


def _float_bits(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64) + 0.0  # -0.0 -> 0.0
    bits = v.view(np.uint64).copy()
    bits[np.isnan(v)] = _NAN
    return bits


def _segments(elem: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Per cell (cells given by ``offsets``), the sum of its elements mixed with their position in the cell."""
    n = offsets.size - 1
    if elem.size == 0:
        return np.zeros(n, np.uint64)
    lens = np.diff(offsets)
    pos = np.arange(elem.size, dtype=np.int64) - np.repeat(offsets[:-1] - offsets[0], lens)
    terms = _mix(elem ^ (pos.astype(np.uint64) * _GOLD))
    cs = np.zeros(elem.size + 1, np.uint64)
    np.cumsum(terms, out=cs[1:])
    rel = offsets - offsets[0]
    return (cs[rel[1:]] - cs[rel[:-1]]) ^ lens.astype(np.uint64)


def _offsets(arr) -> np.ndarray:
    """The ``len(arr) + 1`` offsets of a string, binary or list array (its slice offset applied)."""
    t = arr.type
    wide = pa.types.is_large_string(t) or pa.types.is_large_binary(t) or pa.types.is_large_list(t)
    buf = arr.buffers()[1]
    offs = np.frombuffer(buf, np.int64 if wide else np.int32) if buf is not None else np.zeros(1, np.int32)
    return offs[arr.offset: arr.offset + len(arr) + 1].astype(np.int64)


def _values(arr: pa.Array) -> Optional[np.ndarray]:
    """64 bits per value of ``arr`` (nulls: anything; the caller masks them), or None: nulls only."""
    t = arr.type
    if pa.types.is_null(t):
        return None
    if pa.types.is_dictionary(t):
        arr, t = arr.cast(t.value_type), t.value_type
    if pa.types.is_timestamp(t):
        arr = arr.cast(pa.timestamp("us", tz=t.tz)).cast(pa.int64())
        return _float_bits((arr.fill_null(0) if arr.null_count else arr).to_numpy())
    if pa.types.is_integer(t):  # as floats (a merge may promote them), unless too large to be exact
        arr = arr.cast(pa.int64()) if t != pa.int64() else arr
        v = (arr.fill_null(0) if arr.null_count else arr).to_numpy(zero_copy_only=False).astype(np.int64)
        big = np.abs(v) > 2 ** 53  # each value by itself: a column's other values must not change its bits
        bits = _float_bits(np.where(big, 0, v))
        if big.any():
            bits[big] = v[big].view(np.uint64) ^ _GOLD
        return bits
    if pa.types.is_boolean(t) or pa.types.is_floating(t):
        arr = arr.cast(pa.float64()) if t != pa.float64() else arr
        return _float_bits((arr.fill_null(0.0) if arr.null_count else arr).to_numpy(zero_copy_only=False))
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_binary(t) or pa.types.is_large_binary(t):
        if len(arr) > 64:  # most text columns repeat a few values (status, code, host): hash each value once
            enc = arr.dictionary_encode()
            if len(enc.dictionary) < len(arr) // 2:
                idx = enc.indices.fill_null(0).to_numpy(zero_copy_only=False)
                return _values(enc.dictionary)[idx] if len(enc.dictionary) else np.zeros(len(arr), np.uint64)
        if arr.null_count and (pa.types.is_string(t) or pa.types.is_large_string(t)):
            arr = arr.fill_null("")
        offs = _offsets(arr)
        data = arr.buffers()[2]
        raw = np.frombuffer(data, np.uint8) if data is not None else np.zeros(0, np.uint8)
        elem = raw[offs[0]:offs[-1]].astype(np.uint64)
        return _segments(elem, offs)
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        offs = _offsets(arr)
        flat = arr.values.slice(int(offs[0]), int(offs[-1] - offs[0]))
        inner = _values(flat)
        elem = np.zeros(len(flat), np.uint64) if inner is None else inner
        if flat.null_count:
            elem = np.where(np.asarray(flat.is_null().to_numpy(zero_copy_only=False), dtype=bool), _NAN, elem)
        return _segments(elem, offs - offs[0])
    # anything else: by its text (slow, but no such column is written)
    strs = pa.array([None if v is None else str(v) for v in arr.to_pylist()], pa.string())
    return _values(strs)


def row_checks(table: pa.Table, skip=SKIP_COLUMNS) -> np.ndarray:
    """The checksum of every row of ``table`` (uint64 array), over its columns but ``skip``."""
    n = table.num_rows
    out = np.zeros(n, np.uint64)
    if n == 0:
        return out
    for name in table.column_names:
        if name in skip:
            continue
        col = table.column(name)
        arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        if isinstance(arr, pa.ChunkedArray):  # zero chunks
            continue
        vals = _values(arr)
        if vals is None:
            continue
        terms = _mix(vals ^ _name_key(name))
        if arr.null_count:
            terms[np.asarray(arr.is_null().to_numpy(zero_copy_only=False), dtype=bool)] = 0
        out += terms
    return out


def slice_checks(table: pa.Table, key: str = "run_id") -> dict:
    """``{run id: checksum}`` of each run's rows of ``table`` (a steps or horizons table), in their order."""
    if table is None or table.num_rows == 0 or key not in table.column_names:
        return {}
    rows = row_checks(table, skip=SKIP_COLUMNS | {key})
    enc = table.column(key).combine_chunks().dictionary_encode()
    codes = np.asarray(enc.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    order = np.argsort(codes, kind="stable")
    sc = codes[order]
    starts = np.flatnonzero(np.r_[True, sc[1:] != sc[:-1]])
    counts = np.diff(np.r_[starts, sc.size])
    pos = np.arange(sc.size, dtype=np.int64) - np.repeat(starts, counts)
    terms = _mix(rows[order] ^ (pos.astype(np.uint64) * _GOLD))
    cs = np.zeros(sc.size + 1, np.uint64)
    np.cumsum(terms, out=cs[1:])
    sums = cs[starts + counts] - cs[starts]
    names = enc.dictionary.to_pylist()
    return {names[c]: _signed(s ^ np.uint64(cnt)) for c, s, cnt in zip(sc[starts], sums, counts)}


def _signed(u) -> int:
    """A uint64 as the signed int64 with the same bits (Parquet's int64)."""
    return int(np.asarray(u, np.uint64).view(np.int64))


def check_rows(table: pa.Table) -> np.ndarray:
    """Per row of a runs table: True where its ``row_check`` is recorded and differs from its values' checksum
    (a damaged row); False where it matches or where none is recorded (a row written before checksums)."""
    n = table.num_rows
    if n == 0 or ROW_CHECK not in table.column_names:
        return np.zeros(n, bool)
    rec = table.column(ROW_CHECK)
    try:
        stored = rec.cast(pa.int64())
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return np.ones(n, bool)  # a checksum that is not a number: damaged
    missing = np.asarray(pc.is_null(stored).to_numpy(zero_copy_only=False), dtype=bool)
    want = stored.fill_null(0).to_numpy().astype(np.int64).view(np.uint64)
    return (row_checks(table) != want) & ~missing


def signed_checks(table: pa.Table) -> list:
    """:func:`row_checks` of ``table`` as signed int64 ints (the stored form)."""
    return row_checks(table).view(np.int64).tolist()

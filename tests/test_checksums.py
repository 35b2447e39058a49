"""Row and slice checksums (runs/checksums.py, issue 28): what must not change them and what must.

Independent reference: the same rows re-encoded through Parquet and through the store's own merges (type
promotion, a column missing vs null, slicing, chunking) keep their checksums; any one value changed, reordered
or moved between columns changes them.
"""
import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fpirhc.runs.checksums import check_rows, row_checks, slice_checks
from fpirhc.runs.tables import combine, rows_table


def _rows():
    t = pd.Timestamp("2026-12-20T12:00:00.123456Z")
    return [{"i": 1, "x": 2.5, "s": "héllo", "l": [1.0, 2.0], "t": t, "n": None, "b": True, "big": 2 ** 62},
            {"i": 2, "x": math.nan, "s": "", "l": [], "t": t, "n": None, "b": False, "big": -5},
            {"i": 3, "x": -0.0, "s": "a,b c", "l": [3.0], "t": t, "n": None, "b": True, "big": 7}]


def test_what_keeps_a_checksum(tmp_path):
    t = rows_table(_rows())
    c = row_checks(t)
    assert len(set(c.tolist())) == 3
    pq.write_table(t, tmp_path / "a.parquet", write_page_checksum=True)
    assert (row_checks(pq.read_table(tmp_path / "a.parquet")) == c).all()           # through Parquet
    assert (row_checks(t.set_column(0, "i", pa.array([1.0, 2.0, 3.0]))) == c).all()  # int promoted to float
    assert (row_checks(t.drop_columns(["n"])) == c).all()                           # all-null column missing
    assert (row_checks(t.slice(1)) == c[1:]).all()                                  # a slice, with offsets
    assert (row_checks(pa.concat_tables([t.slice(0, 1), t.slice(1)])) == c).all()  # chunked
    x = t.column_names.index("x")
    assert (row_checks(t.set_column(x, "x", pa.array([2.5, math.nan, 0.0]))) == c).all()  # -0.0 is 0.0
    other = rows_table([{"i": 9, "z": "only here"}])
    merged, left = combine([t, other])
    assert not left and (row_checks(merged)[:3] == c).all()                        # merged with other columns
    assert row_checks(merged)[3] == row_checks(other)[0]


@pytest.mark.parametrize("col, values", [
    ("i", [1, 2, 4]), ("x", [2.5000000000000004, math.nan, -0.0]), ("s", ["hèllo", "", "a,b c"]),
    ("l", [[2.0, 1.0], [], [3.0]]), ("l", [[1.0, 2.0], [0.0], [3.0]]), ("b", [False, False, True]),
    ("big", [2 ** 62 + 1, -5, 7]),
])
def test_any_one_changed_value_changes_its_rows_checksum_only(col, values):
    t = rows_table(_rows())
    c = row_checks(t)
    i = t.column_names.index(col)
    d = row_checks(t.set_column(i, t.schema.field(i), pa.array(values, t.schema.field(i).type)))
    assert (d != c).sum() == 1


def test_swapped_columns_and_check_rows():
    t = rows_table([{"a": 1.0, "b": 2.0}])
    u = rows_table([{"a": 2.0, "b": 1.0}])
    assert row_checks(t)[0] != row_checks(u)[0]
    stored = t.append_column("row_check", pa.array(row_checks(t).view(np.int64)))
    assert check_rows(stored).tolist() == [False]
    bad = stored.set_column(0, "a", pa.array([1.5]))
    assert check_rows(bad).tolist() == [True]
    assert check_rows(t).tolist() == [False]  # no checksum recorded: a row written before them


def test_slice_checksums_are_per_run_and_order_sensitive():
    t = pa.table({"run_id": ["x", "x", "y", "x"], "v": [1.0, 2.0, 3.0, 4.0]})
    s = slice_checks(t)
    assert s["x"] == slice_checks(t.filter(pa.array([True, True, False, True])))["x"]
    assert s["y"] == slice_checks(t.slice(2, 1))["y"]
    swapped = pa.table({"run_id": ["x", "x", "y", "x"], "v": [2.0, 1.0, 3.0, 4.0]})
    assert slice_checks(swapped)["x"] != s["x"] and slice_checks(swapped)["y"] == s["y"]

"""Filters on the runs table: ``column=value`` / ``column=[values]`` / ``column=(tuple)``, checked against the
columns there are (a did-you-mean for a typo), pushed down into Arrow where they are plain scalars, and applied
exactly on the pandas frame (:func:`filter_frame`) after the push-down. Used by :meth:`fpirhc.runs.store.Store.runs`.
"""
from __future__ import annotations

import difflib

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

__all__ = ["check_columns", "push_down", "filter_frame"]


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

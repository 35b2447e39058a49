"""Grouped summaries of the runs table and their text forms; the ``python -m fpirhc.analysis summary`` command.

CLI::

    python -m fpirhc.analysis summary [--store PATH] [--by horizon,optimizer.iterations]
                                      [--metrics rms_error,delay_q1] [--where scenario=fig9]
                                      [--include diverged] [--pool KEY,...|all] [--strict] [--no-check]

Runs that differ in a config key outside ``--by`` are not averaged together: the key is added to the
grouping (or ``--strict`` refuses). Only ok runs enter the metrics unless ``--include`` names more statuses.
Each run's files are read first (``check_files``): a run whose steps or horizons cannot be read is counted
as ``n_unreadable``, never as ok.
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Iterable, Optional, Sequence

import numpy as np
import pandas as pd

from .fidelity import with_fidelity
from .load import UNREADABLE, check_files, config_columns

__all__ = ["DEFAULT_METRICS", "COUNT_COLUMNS", "summary_table", "differing_keys", "MixedRunsError", "format_markdown",
           "main"]

DEFAULT_METRICS = ("rms_error", "rms_error_q1", "rms_error_q2", "delay_q1", "delay_q2", "grad_ratio_median",
                   "max_abs_F")
"""Metrics :func:`summary_table` reports when none are named."""

COUNT_COLUMNS = ("n_runs", "n_ok", "n_diverged", "n_failed", "n_unreadable")
"""The counts of every summary row: all runs of the group, then by status."""

_DESCRIPTION = "Analysis of fpirhc runs: tidy loaders, grouped summaries, the paper's claims, and plotting helpers."


class MixedRunsError(ValueError):
    """Runs that differ in a config key would be averaged together (``summary_table(..., split=False)``)."""

    def __init__(self, keys: Sequence[str], by: Sequence[str]):
        self.keys = list(keys)
        super().__init__(f"runs that differ in {', '.join(self.keys)} would be averaged in one row of "
                         f"{','.join(by) or 'the table'}; group by them too, or pool them explicitly")


def _groupable(col: pd.Series) -> pd.Series:
    """List cells (plant.m, q0_offset) as strings, so that they can be grouped on and compared."""
    if col.map(lambda v: isinstance(v, (list, tuple, np.ndarray))).any():
        return col.map(lambda v: str(list(np.asarray(v).tolist())) if v is not None else None)
    return col


def differing_keys(runs: pd.DataFrame, by: Sequence[str] = (), pool: Sequence[str] = ()) -> list[str]:
    """The config columns (``fpirhc.runs.config.flatten`` order) whose value differs among the runs of one
    group of ``by`` (among all runs when ``by`` is empty), other than ``by`` and ``pool`` themselves."""
    by = [b for b in by if b]
    df = pd.DataFrame({c: _groupable(runs[c]) for c in [*by, *config_columns(runs)] if c in runs.columns})
    out = []
    for c in config_columns(runs):
        if c in by or c in pool or c in out:
            continue
        if by:
            n = df.groupby(by, dropna=False, sort=False)[c].nunique(dropna=False)
            varies = bool((n > 1).any())
        else:
            varies = df[c].nunique(dropna=False) > 1
        if varies:
            out.append(c)
    return out


def summary_table(runs: pd.DataFrame, by: Sequence[str] = ("scenario", "horizon"),
                  metrics: Optional[Sequence[str]] = None, agg: str = "mean", include: Sequence[str] = ("ok",),
                  pool: Sequence[str] | str = (), split: bool = True) -> pd.DataFrame:
    """Metrics of ``runs`` grouped by config columns, e.g. RMS error by horizon x iterations x step rule.

    Returns one row per group with the columns ``by``, then the config keys the table was also grouped by
    (below), ``n_runs``, ``n_ok``, ``n_diverged``, ``n_failed``, ``n_unreadable`` and ``agg`` (mean, median,
    min, max) of each metric over the group's runs whose status is in ``include`` (default: ok only; diverged,
    failed and unreadable runs are counted but their metrics left out unless ``include`` names them).

    Unlike runs are never averaged silently: every config key that differs among the runs of one group of
    ``by`` is added to the grouping (``split=True``; the added keys are in ``table.attrs["split_by"]``), or
    ``split=False`` raises :class:`MixedRunsError` naming them. ``pool`` names the keys that may be averaged
    over (``"all"``: every key, the grouping is exactly ``by``). Unknown column names raise ``KeyError``
    naming the allowed ones. Mark runs with unreadable files first with :func:`fpirhc.results.load.check_files`.
    """
    by = [b for b in by if b]
    if metrics:
        metrics = list(metrics)
    else:  # the defaults that this table has
        metrics = [m for m in DEFAULT_METRICS if m in runs.columns]
    pool = config_columns(runs) if isinstance(pool, str) and pool == "all" else list(pool)
    missing = [c for c in [*by, *metrics] if c not in runs.columns]
    if missing:
        raise KeyError(f"unknown column(s) {missing}; allowed: {', '.join(map(str, runs.columns))}")
    extra = differing_keys(runs, by, pool)
    if extra and not split:
        raise MixedRunsError(extra, by)
    keys = [*by, *extra]
    df = runs.copy()
    for b in keys:  # list cells (plant.m, q0_offset) cannot be grouped on directly
        df[b] = _groupable(df[b])
    status = df["status"].astype(str) if "status" in df else pd.Series("ok", index=df.index)
    df = df.assign(n_runs=1, n_ok=(status == "ok").astype(int), n_diverged=(status == "diverged").astype(int),
                   n_failed=(status == "failed").astype(int), n_unreadable=(status == UNREADABLE).astype(int))
    averaged = status.isin(list(include))
    for m in metrics:
        df[m] = pd.to_numeric(df[m], errors="coerce").where(averaged)
    spec = {c: "sum" for c in COUNT_COLUMNS}
    spec.update({m: agg for m in metrics})
    if keys:
        out = df.groupby(keys, dropna=False, sort=True)[list(spec)].agg(spec).reset_index()
    else:
        out = df[list(spec)].agg(spec).to_frame().T
    out.attrs["split_by"] = extra
    out.attrs["include"] = list(include)
    return out


def fmt_or_na(v) -> str:
    """:func:`_fmt`, with 'n/a' for a value not measured (the claims' text never has an empty placeholder)."""
    return _fmt(v) or "n/a"


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v)).lower()
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v == 0:
            return "0"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.4g}"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def format_markdown(df: pd.DataFrame) -> str:
    """A GitHub markdown table, numbers to 4 significant digits (deterministic, no index)."""
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in df.itertuples(index=False):
        lines.append("| " + " | ".join(_fmt(v).replace("|", "\\|") for v in row) + " |")
    return "\n".join(lines) + "\n"


def _parse_where(items: Iterable[str]) -> dict:
    out = {}
    for it in items or ():
        if "=" not in it:
            raise ValueError(f"expects key=value, got {it!r}")
        k, v = it.split("=", 1)
        vals = []
        for x in v.split(","):
            try:
                vals.append(int(x))
            except ValueError:
                try:
                    vals.append(float(x))
                except ValueError:
                    vals.append({"true": True, "false": False}.get(x.lower(), x))
        out[k] = vals if len(vals) > 1 else vals[0]
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fpirhc.analysis", description=_DESCRIPTION)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("summary", help="print metrics grouped by config columns",
                       description="Metrics grouped by config columns. Runs that differ in any other config key "
                                   "get rows of their own (the keys are added to --by; --pool averages over them, "
                                   "--strict refuses instead); only ok runs enter the metrics unless --include "
                                   "names more statuses; runs whose files cannot be read are counted as "
                                   "n_unreadable.")
    s.add_argument("--store", default=None, help="store path (default $FPIRHC_STORE or ./results)")
    s.add_argument("--by", default="scenario,horizon", help="comma-separated columns (default scenario,horizon)")
    s.add_argument("--metrics", default=None, help=f"comma-separated metrics (default {','.join(DEFAULT_METRICS)})")
    s.add_argument("--agg", default="mean", choices=("mean", "median", "min", "max"))
    s.add_argument("--where", action="append", default=[], help="filter key=value[,value] (repeatable)")
    s.add_argument("--format", default="text", choices=("text", "markdown", "csv"))
    s.add_argument("--include", default="", metavar="STATUS,...",
                   help="statuses whose metrics are averaged besides ok: diverged, failed, unreadable")
    s.add_argument("--pool", default="", metavar="KEY,...|all",
                   help="config keys to average over instead of splitting rows on them ('all': group by --by only)")
    s.add_argument("--strict", action="store_true",
                   help="exit 2 naming the keys when runs that differ would share a row, instead of splitting")
    s.add_argument("--no-check", action="store_true",
                   help="do not read every run's steps and horizons files (faster; unreadable runs then count as "
                        "their recorded status)")
    a = p.parse_args(argv)
    from ..runs import store as _store

    path = _store.resolve_store(a.store)
    try:
        where = _parse_where(a.where)
        runs = with_fidelity(_store.Store(path).runs(where=where or None))
    except (KeyError, ValueError) as e:  # a malformed --where or a column no run has: bad input, one line
        print(f"error: --where: {e.args[0] if isinstance(e, KeyError) else e}", file=sys.stderr)
        return 2
    if not a.no_check:  # before anything else: the runs of an unreadable runs file are counted, not dropped
        runs = check_files(runs if runs is not None else pd.DataFrame(), path)
    if runs is None or not len(runs):
        print(f"no runs in store {path}" + (f" match --where {' '.join(a.where)}" if a.where else ""), file=sys.stderr)
        return 1
    by = [b.strip() for b in a.by.split(",") if b.strip()]
    metrics = [m.strip() for m in a.metrics.split(",")] if a.metrics else None
    include = ["ok"] + [x.strip() for x in a.include.split(",") if x.strip()]
    bad = [x for x in include if x not in ("ok", "diverged", "failed", UNREADABLE)]
    if bad:
        print(f"error: --include {','.join(bad)} unknown; allowed: diverged, failed, {UNREADABLE}", file=sys.stderr)
        return 2
    pool = "all" if a.pool.strip() == "all" else [k.strip() for k in a.pool.split(",") if k.strip()]
    unknown = [k for k in (pool if pool != "all" else []) if k not in runs.columns]
    if unknown:
        print(f"error: --pool {','.join(unknown)}: no such config column; allowed: "
              f"{', '.join(config_columns(runs))}", file=sys.stderr)
        return 2
    try:
        table = summary_table(runs, by=by, metrics=metrics, agg=a.agg, include=include, pool=pool,
                              split=not a.strict)
    except (KeyError, MixedRunsError) as e:
        print(f"error: {e.args[0]}", file=sys.stderr)
        return 2
    status = runs["status"].astype(str)
    for r in runs[status == UNREADABLE].itertuples(index=False):
        print(f"note: run {r.run_id} is unreadable ({r.error}); recompute it (its sweep with force=true)",
              file=sys.stderr)
    if table.attrs.get("split_by"):
        print(f"note: also grouped by {', '.join(table.attrs['split_by'])}: they differ among runs of the same "
              f"{','.join(by) or 'table'} (--pool KEY,... or --pool all averages over them)", file=sys.stderr)
    left_out = int((~status.isin(include)).sum())
    if left_out:
        print(f"note: {left_out} diverged/failed/unreadable run(s) counted but not in the metrics "
              f"(--include diverged,... to average them too)", file=sys.stderr)
    if a.format == "markdown":
        print(format_markdown(table), end="")
    elif a.format == "csv":
        print(table.to_csv(index=False), end="")
    else:
        with pd.option_context("display.max_columns", None, "display.width", 200):
            print(f"store: {path}  ({len(runs)} runs; {a.agg} per group over {'/'.join(include)} runs)")
            print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0

"""Grouped summaries of the runs table and their text forms; the ``python -m fpirhc.analysis summary`` command.

CLI::

    python -m fpirhc.analysis summary [--store PATH] [--by horizon,optimizer.iterations]
                                      [--metrics rms_error,delay_q1] [--where scenario=fig9]
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Iterable, Optional, Sequence

import numpy as np
import pandas as pd

__all__ = ["DEFAULT_METRICS", "summary_table", "format_markdown", "main"]

DEFAULT_METRICS = ("rms_error", "rms_error_q1", "rms_error_q2", "delay_q1", "delay_q2", "grad_ratio_median",
                   "max_abs_F")
"""Metrics :func:`summary_table` reports when none are named."""

_DESCRIPTION = "Analysis of fpirhc runs: tidy loaders, grouped summaries, the paper's claims, and plotting helpers."


def summary_table(runs: pd.DataFrame, by: Sequence[str] = ("scenario", "horizon"),
                  metrics: Optional[Sequence[str]] = None, agg: str = "mean") -> pd.DataFrame:
    """Metrics of ``runs`` grouped by config columns, e.g. RMS error by horizon x iterations x step rule.

    Returns one row per group with the columns ``by``, ``n_runs``, ``n_ok``, ``n_diverged``, ``n_failed`` and
    ``agg`` (mean, median, min, max) of each metric over the group's runs (failed runs carry no metrics).
    Unknown column names raise ``KeyError`` naming the allowed ones.
    """
    by = [b for b in by if b]
    if metrics:
        metrics = list(metrics)
    else:  # the defaults that this table has
        metrics = [m for m in DEFAULT_METRICS if m in runs.columns]
    missing = [c for c in [*by, *metrics] if c not in runs.columns]
    if missing:
        raise KeyError(f"unknown column(s) {missing}; allowed: {', '.join(map(str, runs.columns))}")
    df = runs.copy()
    for b in by:  # list cells (plant.m, q0_offset) cannot be grouped on directly
        if df[b].map(lambda v: isinstance(v, (list, tuple, np.ndarray))).any():
            df[b] = df[b].map(lambda v: str(list(np.asarray(v).tolist())) if v is not None else None)
    status = df["status"].astype(str) if "status" in df else pd.Series("ok", index=df.index)
    df = df.assign(n_runs=1, n_ok=(status == "ok").astype(int), n_diverged=(status == "diverged").astype(int),
                   n_failed=(status == "failed").astype(int))
    for m in metrics:
        df[m] = pd.to_numeric(df[m], errors="coerce")
    spec = {c: "sum" for c in ("n_runs", "n_ok", "n_diverged", "n_failed")}
    spec.update({m: agg for m in metrics})
    if by:
        out = df.groupby(by, dropna=False, sort=True)[list(spec)].agg(spec).reset_index()
    else:
        out = df[list(spec)].agg(spec).to_frame().T
    return out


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
            raise SystemExit(f"--where expects key=value, got {it!r}")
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
    s = sub.add_parser("summary", help="print metrics grouped by config columns")
    s.add_argument("--store", default=None, help="store path (default $FPIRHC_STORE or ./results)")
    s.add_argument("--by", default="scenario,horizon", help="comma-separated columns (default scenario,horizon)")
    s.add_argument("--metrics", default=None, help=f"comma-separated metrics (default {','.join(DEFAULT_METRICS)})")
    s.add_argument("--agg", default="mean", choices=("mean", "median", "min", "max"))
    s.add_argument("--where", action="append", default=[], help="filter key=value[,value] (repeatable)")
    s.add_argument("--format", default="text", choices=("text", "markdown", "csv"))
    a = p.parse_args(argv)
    from ..runs import store as _store

    path = _store.resolve_store(a.store)
    runs = _store.Store(path).runs(where=_parse_where(a.where) or None)
    if runs is None or not len(runs):
        print(f"no runs in store {path}", file=sys.stderr)
        return 1
    by = [b.strip() for b in a.by.split(",") if b.strip()]
    metrics = [m.strip() for m in a.metrics.split(",")] if a.metrics else None
    try:
        table = summary_table(runs, by=by, metrics=metrics, agg=a.agg)
    except KeyError as e:
        print(f"error: {e.args[0]}", file=sys.stderr)
        return 2
    if a.format == "markdown":
        print(format_markdown(table), end="")
    elif a.format == "csv":
        print(table.to_csv(index=False), end="")
    else:
        with pd.option_context("display.max_columns", None, "display.width", 200):
            print(f"store: {path}  ({len(runs)} runs; {a.agg} per group)")
            print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

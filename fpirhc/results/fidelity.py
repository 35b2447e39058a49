"""Fidelity against the paper's figures: each run's ranges next to the axes of the figure that shows them.

``data/figure_axes.csv`` lists every quantity whose axis range the paper's text extraction gives, with its
figure, the scenario that draws it, the axis (lo, hi) and the step column (``signal``) it measures. A run's
range of that signal comes from its runs row (``min_<signal>`` / ``max_<signal>``, recorded by the summary;
``grad_before`` and ``eig`` are measured from 0 to ``grad_before_max`` / ``eig_max``).

The score compares magnitudes, which is what differs by decades between a reading and the paper: the
run's extent max(|min|, |max|) against the axis' extent, as ``log10(run / axis)``. ``inside`` within
:data:`FIDELITY_TOL_DECADES` of the axis, else ``too small`` / ``too large``; ``missing`` when the run lacks
the number. A run's ``fidelity_score`` is the fraction of its scenario's quantities inside.
"""
from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["FIDELITY_TOL_DECADES", "figure_axes", "score_quantity", "fidelity_table", "with_fidelity",
           "INSIDE", "TOO_SMALL", "TOO_LARGE", "MISSING"]

FIDELITY_TOL_DECADES = 0.5
"""A run's extent counts as the axis' when within half a decade of it (a factor of about 3): a plotted curve
fills between a third and all of its axis, which is the resolution at which an axis can be read."""

INSIDE, TOO_SMALL, TOO_LARGE, MISSING = "inside", "too small", "too large", "missing"


@lru_cache(maxsize=1)
def _axes() -> pd.DataFrame:
    return pd.read_csv(Path(__file__).with_name("data") / "figure_axes.csv")


def figure_axes() -> pd.DataFrame:
    """The quantities the paper's figures show: figure, scenario, quantity, signal, lo, hi, source."""
    return _axes().copy()


def _measured(row, signal: str) -> tuple[float, float]:
    def num(key):
        try:
            v = float(row.get(key)) if row is not None else math.nan
        except (TypeError, ValueError):
            v = math.nan
        return v

    if signal == "grad_before":
        return 0.0, num("grad_before_max")
    if signal == "eig":
        return 0.0, num("eig_max")
    return num(f"min_{signal}"), num(f"max_{signal}")


def score_quantity(lo: float, hi: float, axis_lo: float, axis_hi: float,
                   tol: float = FIDELITY_TOL_DECADES) -> tuple[float, str]:
    """(log10 of the run's extent over the axis' extent, verdict) for a run's range [lo, hi]."""
    run = max(abs(lo), abs(hi))
    axis = max(abs(axis_lo), abs(axis_hi))
    if not (math.isfinite(run) and axis > 0):
        return math.nan, MISSING
    if run == 0.0:
        return -math.inf, TOO_SMALL
    d = math.log10(run / axis)
    return d, (INSIDE if abs(d) <= tol else (TOO_SMALL if d < 0 else TOO_LARGE))


def fidelity_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per (run, quantity of its scenario): the axis, the run's range, decades off, verdict."""
    axes = _axes()
    rows = []
    for _, r in runs.iterrows():
        for _, q in axes[axes["scenario"] == str(r.get("scenario"))].iterrows():
            lo, hi = _measured(r, q["signal"])
            d, verdict = score_quantity(lo, hi, float(q["lo"]), float(q["hi"]))
            rows.append(dict(run_id=r.get("run_id"), scenario=q["scenario"], figure=q["figure"],
                             quantity=q["quantity"], axis_lo=float(q["lo"]), axis_hi=float(q["hi"]), run_lo=lo,
                             run_hi=hi, decades=d, verdict=verdict))
    cols = ["run_id", "scenario", "figure", "quantity", "axis_lo", "axis_hi", "run_lo", "run_hi", "decades", "verdict"]
    return pd.DataFrame(rows, columns=cols)


def with_fidelity(runs: pd.DataFrame) -> pd.DataFrame:
    """``runs`` with ``fidelity_score`` (fraction of the scenario's quantities inside; nan when the paper shows
    none for it or the run lacks the ranges) and ``fidelity_n`` (how many quantities were scored), to group and
    query like rms_error."""
    out = runs.copy()
    if not len(out):
        return out.assign(fidelity_score=pd.Series(dtype=float), fidelity_n=pd.Series(dtype=int))
    t = fidelity_table(out)
    t = t[t["verdict"] != MISSING]  # a run stored before the ranges were recorded is not scored
    if len(t):
        agg = t.groupby("run_id")["verdict"].agg(fidelity_score=lambda v: float(np.mean(v == INSIDE)),
                                                fidelity_n="size")
    else:
        agg = pd.DataFrame(columns=["fidelity_score", "fidelity_n"])
    out = out.merge(agg, how="left", left_on="run_id", right_index=True)
    out["fidelity_n"] = out["fidelity_n"].fillna(0).astype(int)
    return out

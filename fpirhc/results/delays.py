"""The tracking delay as the claims read it: signed, a lag positive and a lead negative (issue 23).

``delay_q{j}`` of a runs row is the lag of q_j behind its nominal qN_j at the largest cross-correlation
(:func:`fpirhc.method.result.tracking_delay`: positive when q lags). A lead is not a delay: the paper's
"accumulated delay" (Fig. 4) is q behind qN, so the claims never take |delay|. Every claim and table that
speaks of a delay goes through the functions here:

- :func:`dof_delays`: the signed delays of the DoFs a row has;
- :func:`mean_delay`: their mean, signed (a lead of one DoF offsets a lag of the other);
- :func:`lags`: whether the row shows a delay, i.e. *every* DoF lags its nominal and the mean lag exceeds the
  threshold (a lead on any DoF is not "a delay was produced");
- :func:`delay_reduced`: whether a second run's time offset is smaller in magnitude than a reference *lag*
  by the factor given (a lag turned into a larger lead is a slip of the same size, not an improvement).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["DELAY_MIN_S", "HORIZON_DELAY_REL", "dof_delays", "mean_delay", "lags", "delay_reduced", "format_delays",
           "at_window_edge", "MAX_LAG_S"]

DELAY_MIN_S = 0.005
"""A tracking delay counts as present when every DoF's q lags its nominal qN (signed delay > 0: a lead is not a
delay) and the mean lag over the DoFs exceeds 5 ms = 5 control steps: more than one horizon's K = 4 active
steps, so it is not the horizon's own latency or correlation noise at the dt = 1 ms resolution of the
cross-correlation."""

HORIZON_DELAY_REL = 0.9
"""'Longer horizons reduce the delay': the shorter horizon must show a delay (:func:`lags`), else there is
none to reduce (not measurable); the signed mean delay of the longer one must then lie within 90 % of that lag
of zero, on either side (a lag turned into a lead as large is the same slip, not a reduction; smaller changes
are within the 1-step resolution of the delay for typical values)."""


def dof_delays(row) -> list[float]:
    """The signed ``delay_q1``, ``delay_q2``, ... of a runs row (a Series or dict), in DoF order; [] for None.
    A missing or unreadable value is nan."""
    if row is None:
        return []
    keys = sorted((str(k) for k in row.keys() if str(k).startswith("delay_q") and str(k)[7:].isdigit()),
                  key=lambda k: int(k[7:]))
    out = []
    for k in keys:
        try:
            out.append(float(row[k]))
        except (TypeError, ValueError):
            out.append(math.nan)
    return out


MAX_LAG_S = 1.0
"""The largest lag :func:`fpirhc.method.result.tracking_delay` searches (its ``max_lag``), in seconds."""


def at_window_edge(row) -> bool:
    """True when a delay of ``row`` lies at the edge of the lags searched (min(1 s, half the run's steps)): the
    true lag may lie beyond it, so the run is too short to measure it. False when the row does not say its
    ``n_steps`` and ``dt`` (nothing to judge by)."""
    try:
        n, dt = int(row["n_steps"]), float(row["dt"])
    except (KeyError, TypeError, ValueError, IndexError):
        return False
    if not (dt > 0 and n > 0):
        return False
    L = min(int(round(MAX_LAG_S / dt)), n // 2)
    return any(math.isfinite(x) and abs(x) >= (L - 0.5) * dt for x in dof_delays(row))


def mean_delay(row) -> float:
    """The mean of the signed DoF delays [s] (positive: q lags qN on average); nan when none is finite or one
    lies at the edge of the lags searched (:func:`at_window_edge`: not measurable from that run)."""
    d = [x for x in dof_delays(row) if math.isfinite(x)]
    return float(np.mean(d)) if d and not at_window_edge(row) else math.nan


def lags(row, threshold: float) -> bool | None:
    """True when every DoF of ``row`` lags its nominal (delay > 0) and the mean lag exceeds ``threshold`` [s];
    False otherwise; None when the row has no finite delay or one at the edge of the lags searched (not
    measurable)."""
    d = dof_delays(row)
    if not d or not all(math.isfinite(x) for x in d) or at_window_edge(row):
        return None
    return bool(min(d) > 0.0 and float(np.mean(d)) > threshold)


def delay_reduced(reference_lag: float, other: float, rel: float) -> bool:
    """Whether the signed mean delay ``other`` is within ``rel`` x ``reference_lag`` of zero, on either side
    (``reference_lag`` > 0: the lag to reduce)."""
    return bool(math.isfinite(other) and abs(other) < rel * reference_lag)


def format_delays(row, fmt) -> str:
    """'q1 +0.012, q2 -0.004' (signed, with ``fmt`` for the numbers)."""
    return ", ".join(f"q{j} {'+' if x > 0 else ''}{fmt(x)}" for j, x in enumerate(dof_delays(row), 1))

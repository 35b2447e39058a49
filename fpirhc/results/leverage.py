"""The horizon-leverage study (sweeps/horizon_leverage.yaml, issue 10): its table and its claims.

The paper's horizon spans (N - 1) dt = 5 ms; over that span a force moves q by about dt^2 F / m, so even the
converged optimum barely bends the trajectory. The study varies the span through N and the grid spacing
``horizon_dt``, compares the paper's iteration (transpose, 21 steps) with the converged optimum (shooting),
the paper's adaptive tracking (``tracking.mode=track``) with classical RHC (``direct``: F_opt applied), and
a start on the nominal (where zero force tracks perfectly) with a start 0.5 m off it.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .delays import DELAY_MIN_S as _DELAY_MIN_S
from .delays import HORIZON_DELAY_REL as _DELAY_REL
from .delays import delay_reduced, lags, mean_delay
from .load import select_run
from .summary import fmt_or_na as _fmt

__all__ = ["LEVERAGE_T", "HORIZONS", "GRIDS", "RULES", "MODES", "STARTS", "leverage_table", "leverage_claims",
           "ADAPTIVE_WIN_MIN"]

LEVERAGE_T = 3.0
"""Simulated time of the study's runs [s]."""
HORIZONS = (6, 10, 20, 40)
GRIDS = (0.001, 0.005, 0.01, 0.025)
"""horizon_dt values [s] (0.001 = dt is stored as 0, the default)."""
RULES = ("transpose", "shooting")
MODES = ("track", "direct")
STARTS = {"on the nominal": [0.0, 0.0], "0.5 m off": [0.5, -0.5]}
ADAPTIVE_WIN_MIN = 0.5
"""'Adaptive tracking beats applying the optimised forces': the adaptive run has the lower rms error against
the nominal in more than half of the (scenario, N, horizon_dt) cells from the offset start (a diverged run
loses to one that is not); contradicted otherwise."""



def _num(row, key) -> float:
    if row is None:
        return float("nan")
    try:
        return float(row.get(key))
    except (TypeError, ValueError):
        return float("nan")


def _delay(row) -> float:
    return mean_delay(row) if row is not None else math.nan


def _select(runs, scenario, N, hdt, rule, mode, start):
    ov = {"horizon": N, "horizon_dt": 0.0 if abs(hdt - 1e-3) < 1e-12 else hdt, "optimizer.rule": rule,
          "tracking.mode": mode, "q0_offset": list(start)}
    return select_run(runs, scenario, LEVERAGE_T, **ov)


def leverage_table(runs: pd.DataFrame, scenarios=("fig9", "fig5")) -> pd.DataFrame:
    """One row per study cell: scenario, N, horizon_dt, span [s], rule, mode, start, status, rms, delay (the signed
    mean over the DoFs, positive = q lags qN), max |F|."""
    rows = []
    for s in scenarios:
        for start_name, start in STARTS.items():
            for mode in MODES:
                for rule in RULES:
                    for hdt in GRIDS:
                        for N in HORIZONS:
                            r = _select(runs, s, N, hdt, rule, mode, start)
                            rows.append(dict(scenario=s, start=start_name, mode=mode, rule=rule, horizon=N,
                                             horizon_dt=hdt, span=(N - 1) * hdt,
                                             status=str(r["status"]) if r is not None else "missing",
                                             rms_error=_num(r, "rms_error"), delay=_delay(r),
                                             max_abs_F=_num(r, "max_abs_F"),
                                             run_id=str(r["run_id"]) if r is not None else None))
    return pd.DataFrame(rows)


def leverage_claims(runs: pd.DataFrame, add, verdicts: tuple[str, str, str]) -> None:
    """Add the study's claims through ``add(claim, paper, measure, value, threshold, verdict, used)``;
    ``verdicts`` = (supported, contradicted, not measurable) as :mod:`fpirhc.results.claims` spells them."""
    SUPPORTED, CONTRADICTED, NOT_MEASURABLE = verdicts
    if len(runs) and "T" in runs.columns:  # the study's runs only, once (each cell's selection then reads few rows)
        runs = runs[np.isclose(pd.to_numeric(runs["T"], errors="coerce"), LEVERAGE_T, rtol=1e-12, atol=0)]
    on, off = STARTS["on the nominal"], STARTS["0.5 m off"]
    for rule, label in (("transpose", "the paper's iteration (transpose, 21 steps)"),
                        ("shooting", "the converged optimum (shooting)")):
        short = _select(runs, "fig9", 6, 0.001, rule, "track", on)
        # the longest span whose run ended ok (a run that diverged has no delay to compare)
        cells = sorted(((N - 1) * h, N, h) for N in HORIZONS for h in GRIDS)
        long_, span = None, math.nan
        for sp, N, h in reversed(cells):
            r = _select(runs, "fig9", N, h, rule, "track", on)
            if r is not None and str(r["status"]) == "ok":
                long_, span = r, sp
                break
        d0, d1 = _delay(short), _delay(long_)
        if short is None or long_ is None or span <= 0.005 or not lags(short, _DELAY_MIN_S):
            verdict = NOT_MEASURABLE
        else:
            verdict = SUPPORTED if delay_reduced(d0, d1, _DELAY_REL) else CONTRADICTED
        longer = "no run of the study ended ok" if long_ is None else (f"N = {int(long_['horizon'])}, horizon_dt = "
                                           f"{1e3 * (float(long_['horizon_dt']) or 1e-3):g} ms")
        add(f"fig9: a longer horizon reduces the delay, with {label}",
            "Conclusions: 'by increasing the horizon length the optimization gets more possibility for improving "
            "the delay' (an open question)",
            "signed mean delay of q behind qN [s], adaptive tracking from the nominal's start: horizon span 5 ms "
            "(N = 6, 1 ms) vs the longest span of the study whose run ended ok",
            f"5 ms: {_fmt(d0)} s (rms {_fmt(_num(short, 'rms_error'))} m); {_fmt(1e3 * span)} ms ({longer}): "
            f"{_fmt(d1)} s (rms {_fmt(_num(long_, 'rms_error'))} m)",
            f"|longest| < {_DELAY_REL} x the 5 ms span's lag (every DoF lags there, mean > {_DELAY_MIN_S} s)",
            verdict, [short, long_])
    wins, cells, used, ratios = 0, 0, [], []
    for s in ("fig9", "fig5"):
        for hdt in GRIDS:
            for N in HORIZONS:
                a = _select(runs, s, N, hdt, "shooting", "track", off)
                b = _select(runs, s, N, hdt, "shooting", "direct", off)
                if a is None or b is None:
                    continue
                cells += 1
                used += [a, b]
                ok_a, ok_b = str(a["status"]) == "ok", str(b["status"]) == "ok"
                ea, eb = _num(a, "rms_error"), _num(b, "rms_error")
                if ok_a and ok_b:
                    wins += ea < eb
                    ratios.append(ea / eb if eb > 0 else math.inf)
                else:
                    wins += ok_a and not ok_b
    frac = wins / cells if cells else math.nan
    med = float(np.median(ratios)) if ratios else math.nan
    add("adaptive tracking of the optimised trajectory beats applying the optimised forces",
        "Sec. 1, Fig. 1: the optimised trajectory is tracked by the adaptive controller instead of applying F_opt",
        "fraction of (scenario, N, horizon_dt) cells, shooting, 0.5 m off the nominal, where the adaptive run's rms "
        "error is the lower (a diverged run loses)",
        f"{wins} of {cells} ({_fmt(frac)}); median rms(adaptive) / rms(direct) {_fmt(med)}",
        f"> {ADAPTIVE_WIN_MIN}",
        NOT_MEASURABLE if not cells else (SUPPORTED if frac > ADAPTIVE_WIN_MIN else CONTRADICTED), used)

"""The paper's qualitative claims (DESIGN.md section 6), checked from the runs table only.

:func:`evaluate_claims` gives one row per claim with its numbers and a verdict; :func:`claims_markdown`
writes claims.md. The thresholds are the named constants below, each with why it was chosen.
"""
from __future__ import annotations

import math
from typing import Optional

import pandas as pd

from .delays import DELAY_MIN_S, HORIZON_DELAY_REL, delay_reduced, format_delays, lags, mean_delay
from .leverage import leverage_claims
from .load import select_run
from .summary import fmt_or_na as _fmt, format_markdown

__all__ = ["evaluate_claims", "claims_markdown", "CLAIM_SCENARIOS", "EXTRA_RUNS", "DELAY_MIN_S", "TAMING_REL_TOL",
           "ADAPTIVE_GAIN_MIN", "GRAD_RATIO_MAX", "EIG_SPAN_MIN_DECADES", "HORIZON_RMS_REL", "HORIZON_DELAY_REL",
           "SUPPORTED", "CONTRADICTED", "NOT_MEASURABLE"]

TAMING_REL_TOL = 0.10
"""'Practically the same result' (paper, Fig. 4 untamed): tamed and untamed RMS errors within 10 % of each
other. Ten percent is below what a reader distinguishes on the paper's plots at their scale."""

ADAPTIVE_GAIN_MIN = 0.9
"""'Adaptivity improves tracking': the adaptive RMS error is below 90 % of the non-adaptive one; a smaller
difference is within what a different step rule or switch time changes (contradicted otherwise)."""

GRAD_RATIO_MAX = 1.0
"""'The iteration reduced the norm of grad Psi': the median over horizons of |grad Psi| after / before is
below 1, i.e. in more than half the horizons the iteration ended lower than it started."""

EIG_SPAN_MIN_DECADES = 6.0
"""'Eigenvalues vary over a huge range': the positive J^T J eigenvalues span at least 6 decades. A
first-order iteration like the transpose rule then needs about 1e6 times more steps for its slowest mode
than for its fastest, which is the slow convergence the paper attributes to the spread."""

HORIZON_RMS_REL = 0.9
"""The same question asked of the RMS error against the nominal (the delay is what the paper names, but a
deviation that is not a time shift shows up only here): longest horizon below 90 % of N = 6."""

CLAIM_SCENARIOS = {
    "fig4": {}, "fig4_untamed": {}, "fig5_nonadaptive": {}, "fig5": {}, "fig7": {}, "fig9": {},
}
"""The paper runs the claims read (preset, no overrides)."""

EXTRA_RUNS = [
    ("fig9", {"tracking.t_switch": 0.0}),
    ("fig4", {"horizon": 10}), ("fig4", {"horizon": 20}),
    ("fig9", {"horizon": 10}), ("fig9", {"horizon": 20}),
]
"""The runs beyond the ``paper`` sweep the claims need: PID from the start, and longer horizons."""

SUPPORTED, CONTRADICTED, NOT_MEASURABLE = "supported", "contradicted", "not measurable"


def _num(row, key) -> float:
    if row is None or key not in row.index:
        return float("nan")
    try:
        return float(row[key])
    except (TypeError, ValueError):
        return float("nan")


def _usable(row) -> bool:
    return row is not None and str(row.get("status", "ok")) != "failed"


def _switch_reached(row) -> bool:
    """True when the run went past its PD -> PID switch (``tracking.t_switch`` before its end ``t_end`` or T)."""
    t_sw, end = _num(row, "tracking.t_switch"), _num(row, "t_end")
    end = end if math.isfinite(end) else _num(row, "T")
    return not (math.isfinite(t_sw) and math.isfinite(end)) or t_sw < end


def _rid(row) -> str:
    return "-" if row is None else str(row["run_id"])


def evaluate_claims(runs: pd.DataFrame, T: Optional[float] = None) -> pd.DataFrame:
    """Each qualitative claim of the paper with its numbers and a verdict, computed from ``runs`` only.

    ``T`` selects runs of that simulated time (None: the longest stored run of each preset; ``"preset"``: the
    preset's own T, 6 s for the control scenarios). Returns one row
    per claim: ``claim``, ``paper`` (what the paper says), ``measure`` (what is compared), ``value`` (the
    numbers, formatted), ``threshold``, ``verdict`` (supported / contradicted / not measurable), ``runs``.
    """
    sel = {s: select_run(runs, s, T) for s in CLAIM_SCENARIOS}
    rows = []

    def add(claim, paper, measure, value, threshold, verdict, used):
        rows.append(dict(claim=claim, paper=paper, measure=measure, value=value, threshold=threshold,
                         verdict=verdict, runs=", ".join(_rid(r) for r in used)))

    # 1. accumulated delay in fig4: q behind qN on every DoF (signed: a lead is not a delay)
    r = sel["fig4"]
    lag = lags(r, DELAY_MIN_S) if _usable(r) else None
    add("fig4: tracking the optimised trajectory accumulates a delay",
        "Fig. 4: 'an accumulated delay was produced in the tracking of the nominal trajectory'",
        "signed delay of q behind qN per DoF [s] (cross-correlation; positive = q lags, negative = q leads)",
        f"mean {_fmt(mean_delay(r))} ({format_delays(r, _fmt) or 'n/a'}); rms error {_fmt(_num(r, 'rms_error'))} m",
        f"every DoF > 0 and mean > {DELAY_MIN_S} s",
        NOT_MEASURABLE if lag is None else (SUPPORTED if lag else CONTRADICTED), [r])

    # 2. taming makes little difference
    a, b = sel["fig4"], sel["fig4_untamed"]
    ea, eb = _num(a, "rms_error"), _num(b, "rms_error")
    rel = abs(ea - eb) / max(ea, eb) if _usable(a) and _usable(b) and max(ea, eb) > 0 else float("nan")
    add("taming the cost (log) makes little difference",
        "Fig. 4 RHS: without taming 'practically the same result were obtained'",
        "|rms(fig4) - rms(fig4_untamed)| / max", f"{_fmt(rel)} (tamed {_fmt(ea)} m, untamed {_fmt(eb)} m)",
        f"< {TAMING_REL_TOL}",
        NOT_MEASURABLE if math.isnan(rel) else (SUPPORTED if rel < TAMING_REL_TOL else CONTRADICTED), [a, b])

    # 3. adaptivity improves tracking under model error
    a, b = sel["fig5"], sel["fig5_nonadaptive"]
    ea, eb = _num(a, "rms_error"), _num(b, "rms_error")
    ratio = ea / eb if _usable(a) and _usable(b) and eb > 0 else float("nan")
    add("adaptivity improves tracking under model error",
        "Fig. 5: 'the significance of ... the adaptive dynamic tracking are well illustrated'",
        "rms(fig5) / rms(fig5_nonadaptive), error against the nominal",
        f"{_fmt(ratio)} (adaptive {_fmt(ea)} m [{a.get('status') if a is not None else '-'}], non-adaptive "
        f"{_fmt(eb)} m [{b.get('status') if b is not None else '-'}])",
        f"< {ADAPTIVE_GAIN_MIN}",
        NOT_MEASURABLE if math.isnan(ratio) else (SUPPORTED if ratio < ADAPTIVE_GAIN_MIN else CONTRADICTED), [a, b])

    # 4. the iteration lowers |grad Psi|
    for s, fig in (("fig5", "Fig. 6"), ("fig7", "Fig. 7"), ("fig9", "Fig. 9")):
        r = sel[s]
        g = _num(r, "grad_ratio_median") if _usable(r) else float("nan")
        add(f"{s}: the iteration lowers |grad Psi|",
            f"{fig}: 'the iteration reduced the norm of grad Psi'",
            "median over horizons of |grad Psi| after / before",
            f"{_fmt(g)} (before {_fmt(_num(r, 'grad_before_median'))}, after {_fmt(_num(r, 'grad_after_median'))}; "
            f"lower in {_fmt(_num(r, 'grad_reduced_fraction'))} of horizons)",
            f"< {GRAD_RATIO_MAX}",
            NOT_MEASURABLE if math.isnan(g) else (SUPPORTED if g < GRAD_RATIO_MAX else CONTRADICTED), [r])

    # 5. J^T J eigenvalues span a huge range
    for s, fig in (("fig7", "Fig. 8"), ("fig9", "Fig. 9 setting")):
        r = sel[s]
        e = _num(r, "eig_span_decades") if _usable(r) else float("nan")
        add(f"{s}: the J^T J eigenvalues span a huge range",
            f"{fig}: 'the eigenvalues of the estimated J^T J matrix vary over a huge range'",
            "log10(max / min positive eigenvalue) over all horizons",
            f"{_fmt(e)} decades (max {_fmt(_num(r, 'eig_max'))}, min {_fmt(_num(r, 'eig_min'))})",
            f">= {EIG_SPAN_MIN_DECADES} decades",
            NOT_MEASURABLE if math.isnan(e) else (SUPPORTED if e >= EIG_SPAN_MIN_DECADES else CONTRADICTED), [r])

    # 6. PID from the start diverges, PD then PID does not
    pd_pid = sel["fig9"]
    pid = select_run(runs, "fig9", T, **{"tracking.t_switch": 0.0})
    if not (_usable(pd_pid) and _usable(pid)) or not _switch_reached(pd_pid):
        verdict = NOT_MEASURABLE  # no runs, or the preset's run ends before its switch to PID
    elif str(pid["status"]) == "diverged" and str(pd_pid["status"]) == "ok":
        verdict = SUPPORTED
    else:
        verdict = CONTRADICTED
    add("PID from the start diverges, PD then PID does not",
        "Sec. 4: 'in the initial part the PID-type strategy always caused divergence'",
        "status of fig9 with tracking.t_switch=0 vs the preset (t_switch=1 s)",
        f"PID from start: {pid['status'] if pid is not None else 'missing'} (rms {_fmt(_num(pid, 'rms_error'))} m, "
        f"t_end {_fmt(_num(pid, 't_end'))} s); PD then PID: {pd_pid['status'] if pd_pid is not None else 'missing'} "
        f"(rms {_fmt(_num(pd_pid, 'rms_error'))} m, t_end {_fmt(_num(pd_pid, 't_end'))} s)"
        + ("" if pd_pid is None or _switch_reached(pd_pid) else
           f"; the preset's run ends before its switch at t_switch = {_fmt(_num(pd_pid, 'tracking.t_switch'))} s"),
        "diverged vs ok", verdict, [pid, pd_pid])

    # 7. longer horizons reduce the delay
    for s in ("fig4", "fig9"):
        base = sel[s]
        longer = [(n, select_run(runs, s, T, horizon=n)) for n in (10, 20)]
        longer = [(n, r) for n, r in longer if _usable(r)]
        lag6 = lags(base, DELAY_MIN_S) if _usable(base) else None
        d6 = mean_delay(base) if _usable(base) else float("nan")
        ds = [(n, mean_delay(r)) for n, r in longer]
        if not lag6 or not ds:
            verdict = NOT_MEASURABLE
        else:
            verdict = SUPPORTED if delay_reduced(d6, ds[-1][1], HORIZON_DELAY_REL) else CONTRADICTED
        add(f"{s}: a longer horizon reduces the delay",
            "Conclusions: 'by increasing the horizon length the optimization gets more possibility for "
            "improving the delay' (an open question)",
            "signed mean delay of q behind qN [s] at N = 6 vs the longest stored N (10, 20)",
            "; ".join([f"N=6: {_fmt(d6)} s (rms {_fmt(_num(base, 'rms_error'))} m)"]
                      + [f"N={n}: {_fmt(d)} s (rms {_fmt(_num(r, 'rms_error'))} m)" for (n, d), (_, r) in zip(ds, longer)]),
            f"|longest N| < {HORIZON_DELAY_REL} x N=6's lag (N=6: every DoF lags, mean > {DELAY_MIN_S} s)", verdict,
            [base] + [r for _, r in longer])
        e6 = _num(base, "rms_error") if _usable(base) else float("nan")
        es = [(n, _num(r, "rms_error")) for n, r in longer]
        if math.isnan(e6) or not es or math.isnan(es[-1][1]) or e6 <= 0:
            verdict = NOT_MEASURABLE
        else:
            verdict = SUPPORTED if es[-1][1] < HORIZON_RMS_REL * e6 else CONTRADICTED
        add(f"{s}: a longer horizon reduces the tracking error",
            "Conclusions (as for the delay): a longer horizon should reduce the deviation from the nominal",
            "rms error [m] against the nominal at N = 6 vs the longest stored N (10, 20)",
            "; ".join([f"N=6: {_fmt(e6)} m"] + [f"N={n}: {_fmt(e)} m" for n, e in es]),
            f"< {HORIZON_RMS_REL} x N=6", verdict, [base] + [r for _, r in longer])

    # 8. the horizon-leverage study (sweeps/horizon_leverage.yaml): longer spans, converged optimum, classical RHC
    leverage_claims(runs, add, (SUPPORTED, CONTRADICTED, NOT_MEASURABLE))
    return pd.DataFrame(rows)


def claims_markdown(claims: pd.DataFrame, title: str = "Claims of the paper, checked") -> str:
    """claims.md: a summary table then one section per claim."""
    out = [f"# {title}\n", "Verdicts are computed by `fpirhc.analysis.evaluate_claims` from the store's runs table; "
           "thresholds are the named constants in `fpirhc/results/claims.py`.\n",
           format_markdown(claims[["claim", "value", "threshold", "verdict"]])]
    for r in claims.itertuples(index=False):
        out.append(f"\n## {r.claim}\n\n- paper: {r.paper}\n- measure: {r.measure}\n- value: {r.value}\n"
                   f"- threshold: {r.threshold}\n- verdict: **{r.verdict}**\n- runs: {r.runs}\n")
    return "\n".join(out)

"""Analysis of fpirhc runs: tidy loaders, grouped summaries, the paper's claims, and plotting helpers.

Everything here works on pandas DataFrames with the store's columns (see ``fpirhc.store``):

runs
    one row per run: ``run_id``, ``status``, every config value under its dotted name
    (``scenario``, ``horizon``, ``optimizer.iterations``, ...), every scalar of ``Result.summary``
    (``rms_error``, ``delay_q1``, ``grad_ratio_median``, ...), provenance (``version``, ...).
steps / horizons
    the :class:`~fpirhc.method.result.Result` tables plus ``run_id``.

Entry points
    :func:`load` (a store -> :class:`Frames`), :func:`from_results` (``Result`` objects -> the same
    frames, no store needed), :func:`tidy_steps` (per-DoF columns -> long format),
    :func:`summary_table` (grouped metrics), :func:`select_run` (the run of a scenario preset),
    :func:`evaluate_claims` (the paper's qualitative claims from the runs table), and one ``plot_fig*``
    helper per paper figure (2-10), which :mod:`fpirhc.paper` uses.

CLI::

    python -m fpirhc.analysis summary [--store PATH] [--by horizon,optimizer.iterations]
                                      [--metrics rms_error,delay_q1] [--where scenario=fig9]
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from typing import Iterable, Mapping, Optional, Sequence

import numpy as np
import pandas as pd

from .. import __version__
from ..runs.config import SimulationConfig, apply_overrides, flatten
from ..runs.scenarios import SCENARIOS

__all__ = ["Frames", "load", "from_results", "runs_row", "tidy_steps", "config_columns", "summary_table",
           "format_markdown", "select_run", "run_config", "evaluate_claims", "claims_markdown",
           "CLAIM_SCENARIOS", "DEFAULT_METRICS", "FIGURES", "plot_figure",
           "plot_fig2", "plot_fig3", "plot_fig4", "plot_fig5", "plot_fig6", "plot_fig7", "plot_fig8",
           "plot_fig9", "plot_fig10", "main", "DELAY_MIN_S", "HORIZON_DELAY_REL", "HORIZON_RMS_REL", "EXTRA_RUNS"]

DEFAULT_METRICS = ("rms_error", "rms_error_q1", "rms_error_q2", "delay_q1", "delay_q2", "grad_ratio_median",
                   "max_abs_F")
"""Metrics :func:`summary_table` reports when none are named."""

_SUMMARY_DROP = ("status", "message")


# ---------------------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------------------

@dataclass
class Frames:
    """The three tables of a store (or of some runs): runs, steps, horizons (steps/horizons may be None)."""

    runs: pd.DataFrame
    steps: Optional[pd.DataFrame] = None
    horizons: Optional[pd.DataFrame] = None

    def run(self, run_id: str) -> tuple[pd.DataFrame, pd.DataFrame]:
        """(steps, horizons) of one run (columns another run recorded and this one did not are dropped)."""
        s = self.steps[self.steps["run_id"] == run_id] if self.steps is not None else None
        h = self.horizons[self.horizons["run_id"] == run_id] if self.horizons is not None else None
        if s is not None:
            s = s.dropna(axis=1, how="all").reset_index(drop=True)
        if h is not None:
            h = h.reset_index(drop=True)
        return s, h


def config_columns(runs: Optional[pd.DataFrame] = None) -> list[str]:
    """The dotted config column names (``fpirhc.runs.config.flatten``), restricted to ``runs`` if given."""
    cols = list(flatten(SimulationConfig()))
    return [c for c in cols if runs is None or c in runs.columns]


def load(store=None, steps: bool = True, horizons: bool = True, where: Optional[dict] = None,
         **filters) -> Frames:
    """Read a store into :class:`Frames`.

    ``store`` is a path (default: ``fpirhc.store.resolve_store()``: ``$FPIRHC_STORE`` or ``./results``);
    ``where`` / ``filters`` select runs as in ``fpirhc.store.Store.runs``. Steps and horizons are read only
    for the selected runs (pass ``steps=False`` / ``horizons=False`` to skip them).
    """
    from ..runs import store as _store  # the store module is optional for everything else here

    st = _store.Store(_store.resolve_store(store))
    runs = st.runs(where=where, **filters)
    runs = runs.sort_values("run_id", kind="stable").reset_index(drop=True) if len(runs) else runs
    ids = list(runs["run_id"]) if len(runs) else []
    s = st.steps(run_ids=ids) if steps and ids else None
    h = st.horizons(run_ids=ids) if horizons and ids else None
    return Frames(runs, s, h)


def runs_row(result, run_id: str) -> dict:
    """One runs-table row (the store contract's columns, without provenance) for a ``Result``."""
    row = {"run_id": run_id, "status": result.status.value, "error": result.message or None}
    if result.config is not None:
        row.update(flatten(result.config))
    row.update({k: v for k, v in result.summary.items() if k not in _SUMMARY_DROP})
    row["version"] = __version__
    return row


def from_results(results: Mapping[str, object]) -> Frames:
    """Frames for ``{run_id: Result}`` -- the same shape a store gives, without a store."""
    rows, steps, hors = [], [], []
    for rid, res in results.items():
        rows.append(runs_row(res, rid))
        steps.append(res.steps.assign(run_id=rid))
        hors.append(res.horizons.assign(run_id=rid))
    runs = pd.DataFrame(rows)
    s = pd.concat(steps, ignore_index=True) if steps else None
    h = pd.concat([x for x in hors if len(x)], ignore_index=True) if any(len(x) for x in hors) else None
    return Frames(runs, s, h)


def tidy_steps(steps: pd.DataFrame) -> pd.DataFrame:
    """Per-DoF columns (``q1``, ``q2``, ``F_opt1``, ...) -> long format with a ``dof`` column.

    Output columns: ``run_id`` (if present), ``t``, ``horizon``, ``dof`` (1..D) and one column per quantity
    (``q``, ``d1q``, ``r``, ``r_des``, ``r_def``, ``r_est``, ``qN``, ``q_track``, ``q_opt``, ``q_est``, ``F``,
    ``F_opt``, ``lam``; those the run did not record are absent).
    """
    keys = [c for c in ("run_id", "t", "horizon") if c in steps.columns]
    dofs = sorted({int(c[1:]) for c in steps.columns if c[:1] == "q" and c[1:].isdigit()})
    parts = []
    for j in dofs:
        cols = {c: c[: -len(str(j))] for c in steps.columns
                if c not in keys and c.endswith(str(j)) and not c[: -len(str(j))][-1:].isdigit()}
        part = steps[keys + list(cols)].rename(columns=cols)
        part.insert(len(keys), "dof", j)
        parts.append(part)
    out = pd.concat(parts, ignore_index=True)
    return out.sort_values([*(k for k in ("run_id",) if k in keys), "dof", "t"], kind="stable").reset_index(drop=True)


# ---------------------------------------------------------------------------------------------------------
# grouped summaries
# ---------------------------------------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------------------------------------
# selecting the run of a scenario preset
# ---------------------------------------------------------------------------------------------------------

def _same(a, b) -> bool:
    if isinstance(a, (list, tuple, np.ndarray)) or isinstance(b, (list, tuple, np.ndarray)):
        try:
            x, y = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
        except (TypeError, ValueError):
            return False
        return x.shape == y.shape and bool(np.allclose(x, y, rtol=1e-12, atol=0))
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return str(a).lower() == str(b).lower()
    if isinstance(a, (int, float, np.number)) and isinstance(b, (int, float, np.number)):
        return bool(np.isclose(float(a), float(b), rtol=1e-12, atol=0))
    return str(a) == str(b)


def select_run(runs: pd.DataFrame, scenario: str, T: Optional[float] = None, **overrides) -> Optional[pd.Series]:
    """The runs row of preset ``scenario`` with ``overrides`` (dotted keys as ``simulate`` takes them).

    Every config column present in ``runs`` must equal the preset's value, except ``T`` when ``T`` is None
    (then the longest stored run is taken); ``T="preset"`` asks for the preset's own simulated time. Ties are
    broken by ``run_id``; None when nothing matches.
    """
    if runs is None or not len(runs) or "scenario" not in runs.columns:
        return None
    if isinstance(T, str) and T == "preset":
        T = SCENARIOS[scenario].T
    want = flatten(apply_overrides(SCENARIOS[scenario], {**overrides, **({"T": T} if T is not None else {})}))
    cand = runs[runs["scenario"].astype(str) == scenario]
    for col in config_columns(runs):
        if not len(cand):
            break
        if col == "T" and T is None:
            continue
        cand = cand[[_same(v, want[col]) for v in cand[col]]]
    if not len(cand):
        return None
    cand = cand.assign(_T=pd.to_numeric(cand["T"], errors="coerce") if "T" in cand else 0.0)
    cand = cand.sort_values(["_T", "run_id"], ascending=[False, True], kind="stable")
    return cand.iloc[0].drop(labels=["_T"])


def run_config(row: Mapping) -> SimulationConfig:
    """The :class:`SimulationConfig` a runs row was made with (from its dotted config columns)."""
    keys = config_columns()
    vals = {}
    for k in keys:
        if k in row:
            v = row[k]
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, np.generic):
                v = v.item()
            vals[k] = v
    return apply_overrides(SimulationConfig(), vals)


# ---------------------------------------------------------------------------------------------------------
# the paper's claims (DESIGN.md section 6), from the runs table only
# ---------------------------------------------------------------------------------------------------------

DELAY_MIN_S = 0.005
"""A tracking delay counts as present when the mean |delay| over the DoFs exceeds 5 ms = 5 control steps:
more than one horizon's K = 4 active steps, so it is not the horizon's own latency or correlation noise at
the dt = 1 ms resolution of the cross-correlation."""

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

HORIZON_DELAY_REL = 0.9
"""'Longer horizons reduce the delay': the mean |delay| at the longest horizon is below 90 % of the one at
the paper's N = 6 (smaller changes are within the 1-step resolution of the delay for typical values);
contradicted when it is not lower at all, not measurable when N = 6 shows no delay to reduce."""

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


def _mean_abs_delay(row) -> float:
    if row is None:
        return float("nan")
    ds = [abs(_num(row, c)) for c in row.index if str(c).startswith("delay_q")]
    ds = [d for d in ds if not math.isnan(d)]
    return float(np.mean(ds)) if ds else float("nan")


def _usable(row) -> bool:
    return row is not None and str(row.get("status", "ok")) != "failed"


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

    # 1. accumulated delay in fig4
    r = sel["fig4"]
    d = _mean_abs_delay(r) if _usable(r) else float("nan")
    add("fig4: tracking the optimised trajectory accumulates a delay",
        "Fig. 4: 'an accumulated delay was produced in the tracking of the nominal trajectory'",
        "mean |delay_q| [s] (cross-correlation of q vs qN)",
        f"{_fmt(d)} (q1 {_fmt(_num(r, 'delay_q1'))}, q2 {_fmt(_num(r, 'delay_q2'))}); rms error {_fmt(_num(r, 'rms_error'))} m",
        f"> {DELAY_MIN_S} s",
        NOT_MEASURABLE if math.isnan(d) else (SUPPORTED if d > DELAY_MIN_S else CONTRADICTED), [r])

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
    if not (_usable(pd_pid) and _usable(pid)):
        verdict = NOT_MEASURABLE
    elif str(pid["status"]) == "diverged" and str(pd_pid["status"]) == "ok":
        verdict = SUPPORTED
    else:
        verdict = CONTRADICTED
    add("PID from the start diverges, PD then PID does not",
        "Sec. 4: 'in the initial part the PID-type strategy always caused divergence'",
        "status of fig9 with tracking.t_switch=0 vs the preset (t_switch=1 s)",
        f"PID from start: {pid['status'] if pid is not None else 'missing'} (rms {_fmt(_num(pid, 'rms_error'))} m, "
        f"t_end {_fmt(_num(pid, 't_end'))} s); PD then PID: {pd_pid['status'] if pd_pid is not None else 'missing'} "
        f"(rms {_fmt(_num(pd_pid, 'rms_error'))} m, t_end {_fmt(_num(pd_pid, 't_end'))} s)",
        "diverged vs ok", verdict, [pid, pd_pid])

    # 7. longer horizons reduce the delay
    for s in ("fig4", "fig9"):
        base = sel[s]
        longer = [(n, select_run(runs, s, T, horizon=n)) for n in (10, 20)]
        longer = [(n, r) for n, r in longer if _usable(r)]
        d6 = _mean_abs_delay(base) if _usable(base) else float("nan")
        ds = [(n, _mean_abs_delay(r)) for n, r in longer]
        if math.isnan(d6) or not ds or d6 <= DELAY_MIN_S:
            verdict = NOT_MEASURABLE
        else:
            d_long = ds[-1][1]
            verdict = SUPPORTED if d_long < HORIZON_DELAY_REL * d6 else CONTRADICTED
        add(f"{s}: a longer horizon reduces the delay",
            "Conclusions: 'by increasing the horizon length the optimization gets more possibility for "
            "improving the delay' (an open question)",
            "mean |delay_q| [s] at N = 6 vs the longest stored N (10, 20)",
            "; ".join([f"N=6: {_fmt(d6)} s (rms {_fmt(_num(base, 'rms_error'))} m)"]
                      + [f"N={n}: {_fmt(d)} s (rms {_fmt(_num(r, 'rms_error'))} m)" for (n, d), (_, r) in zip(ds, longer)]),
            f"< {HORIZON_DELAY_REL} x N=6 (and N=6 delay > {DELAY_MIN_S} s)", verdict, [base] + [r for _, r in longer])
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
    return pd.DataFrame(rows)


def claims_markdown(claims: pd.DataFrame, title: str = "Claims of the paper, checked") -> str:
    """claims.md: a summary table then one section per claim."""
    out = [f"# {title}\n", "Verdicts are computed by `fpirhc.analysis.evaluate_claims` from the store's runs table; "
           "thresholds are the named constants in `fpirhc/analysis.py`.\n",
           format_markdown(claims[["claim", "value", "threshold", "verdict"]])]
    for r in claims.itertuples(index=False):
        out.append(f"\n## {r.claim}\n\n- paper: {r.paper}\n- measure: {r.measure}\n- value: {r.value}\n"
                   f"- threshold: {r.threshold}\n- verdict: **{r.verdict}**\n- runs: {r.runs}\n")
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------------------
# plotting helpers (one per paper figure)
# ---------------------------------------------------------------------------------------------------------

def _plt():
    """pyplot, on the file-only Agg backend unless the user chose one (MPLBACKEND or an earlier import)."""
    import os

    import matplotlib

    if "matplotlib.pyplot" not in sys.modules and "MPLBACKEND" not in os.environ:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ids(*frames) -> list[str]:
    out = []
    for f in frames:
        if f is not None and "run_id" in getattr(f, "columns", ()):
            for r in pd.unique(f["run_id"]):
                if str(r) not in out:
                    out.append(str(r))
    return out


def _footer(fig, *frames, note: str = ""):
    ids = _ids(*frames)
    text = f"fpirhc {__version__}  |  run ids: {', '.join(ids) if ids else '(not stored)'}"
    if note:
        text += f"  |  {note}"
    fig.text(0.01, 0.005, text, fontsize=6, color="0.35", ha="left", va="bottom")


def _dofs(steps: pd.DataFrame) -> list[int]:
    return sorted({int(c[1:]) for c in steps.columns if c[:1] == "q" and c[1:].isdigit()})


def _label(s: pd.DataFrame) -> str:
    if "scenario" in s.columns and len(s):
        return str(s["scenario"].iloc[0])
    return ""


def _spans_decades(values, decades: float = 2.0) -> bool:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return v.size > 0 and bool(np.all(v > 0)) and np.log10(v.max() / v.min()) > decades


def _adaptive_note(s_or_flag) -> str:
    return f"Time [s], Adaptive Tracking = {int(bool(s_or_flag))}"


def _trajectories(axes, steps, which, adaptive, title):
    """One column of Figs. 4/5/9: per DoF the chosen trajectories vs t."""
    names = {"qN": "qN{j}", "q_opt": "qOpt{j}", "q_est": "qRealEst{j}", "q": "q{j}"}
    styles = {"qN": dict(color="k", lw=1.2, zorder=5), "q_opt": dict(color="tab:orange", lw=0.7, zorder=3),
              "q_est": dict(color="tab:green", lw=1.0, ls="--", zorder=4),
              "q": dict(color="tab:blue", lw=0.7, alpha=0.8, zorder=2)}
    for ax, j in zip(axes, _dofs(steps)):
        for w in which:
            col = f"{w}{j}"
            if col in steps.columns:
                ax.plot(steps["t"], steps[col], label=names[w].format(j=j), **styles[w])
        ax.set_ylabel("[m]")
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel(_adaptive_note(adaptive))


def _grad_norms(ax, horizons, iterations_note=""):
    h = horizons
    ax.plot(h["horizon"], h["grad_before"], lw=0.8, label="Before iteration", color="tab:blue")
    ax.plot(h["horizon"], h["grad_after"], lw=0.8, label="After iteration", color="tab:red", alpha=0.8)
    log = _spans_decades(np.r_[h["grad_before"].to_numpy(float), h["grad_after"].to_numpy(float)])
    if log:
        ax.set_yscale("log")
    ax.set_title("The Gradient Norms |grad Psi|" + (f" ({iterations_note})" if iterations_note else "")
                 + (" -- log scale" if log else ""), fontsize=9)
    ax.set_ylabel("|grad Psi|")
    ax.set_xlabel("Number of horizon")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")


def _forces(ax_opt, ax_ad, steps, adaptive=True):
    for j in _dofs(steps):
        if f"F_opt{j}" in steps.columns:
            ax_opt.plot(steps["t"], steps[f"F_opt{j}"], lw=0.8, label=f"FOpt{j}")
        ax_ad.plot(steps["t"], steps[f"F{j}"], lw=0.8, label=f"FAd{j}")
    ax_opt.set_title("The Optimized and Adaptive Force Components", fontsize=9)
    for ax in (ax_opt, ax_ad):
        ax.set_ylabel("[N]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    ax_ad.set_xlabel(_adaptive_note(adaptive))


def _flag(steps, default=True):
    if "tracking.adaptive" in steps.columns and len(steps):
        return bool(steps["tracking.adaptive"].iloc[0])
    return default


def _new(nrows, ncols, figsize=(12, 7)):
    plt = _plt()
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, squeeze=False)
    return fig, axes


def _finish(fig, *frames, note=""):
    fig.tight_layout(rect=(0, 0.025, 1, 1))
    _footer(fig, *frames, note=note)
    return fig


def _free_panels(decoupled: pd.DataFrame, coupled: pd.DataFrame, titles, x, y, label, ylabel, xlabel, lw):
    """Figs. 2-3: one column per run (decoupled, coupled), one row per DoF; ``x``/``y`` are column templates."""
    fig, axes = _new(2, 2)
    for c, (s, title) in enumerate(zip((decoupled, coupled), titles)):
        for r, j in enumerate(_dofs(s)[:2]):
            ax = axes[r, c]
            ax.plot(s[x.format(j=j)], s[y.format(j=j)], lw=lw, label=label.format(j=j))
            ax.set_ylabel(ylabel.format(j=j))
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
        axes[0, c].set_title(title, fontsize=9)
        axes[1, c].set_xlabel(xlabel)
    return _finish(fig, decoupled, coupled)


def plot_fig2(decoupled: pd.DataFrame, coupled: pd.DataFrame):
    """Fig. 2: free trajectories q1, q2 vs t; decoupled (LHS), coupled (RHS)."""
    return _free_panels(decoupled, coupled, ("The Free Trajectories (decoupled, k12 = 0)",
                                             "The Free Trajectories (coupled, k12 = 16)"),
                        "t", "q{j}", "q{j}", "q{j} [m]", "Time [s]", 1)


def plot_fig3(decoupled: pd.DataFrame, coupled: pd.DataFrame):
    """Fig. 3: free phase trajectories q' vs q; decoupled (LHS), coupled (RHS)."""
    return _free_panels(decoupled, coupled, ("The Free Phase Trajectories (decoupled)",
                                             "The Free Phase Trajectories (coupled)"),
                        "q{j}", "d1q{j}", "q{j}'", "q{j}' [m/s]", "q1, q2 [m]", 0.8)


def plot_fig4(tamed: pd.DataFrame, untamed: pd.DataFrame):
    """Fig. 4: nominal / optimised / estimated / realised per DoF; tamed (LHS), untamed (RHS) costs."""
    fig, axes = _new(2, 2)
    t = "Nominal, Optimized, Estimated, Realized Trajectories"
    _trajectories(axes[:, 0], tamed, ("qN", "q_opt", "q_est", "q"), _flag(tamed, False), t + " (tamed cost)")
    _trajectories(axes[:, 1], untamed, ("qN", "q_opt", "q_est", "q"), _flag(untamed, False), t + " (untamed cost)")
    return _finish(fig, tamed, untamed)


def plot_fig5(nonadaptive: pd.DataFrame, adaptive: pd.DataFrame):
    """Fig. 5: tracking of the estimated trajectory without (LHS) and with (RHS) adaptivity."""
    fig, axes = _new(2, 2)
    t = "The Nominal, Estimated, and Realized Trajectories"
    _trajectories(axes[:, 0], nonadaptive, ("qN", "q_est", "q"), _flag(nonadaptive, False), t + " (non-adaptive)")
    _trajectories(axes[:, 1], adaptive, ("qN", "q_est", "q"), _flag(adaptive, True), t + " (adaptive)")
    return _finish(fig, nonadaptive, adaptive)


def _forces_and_grads(steps, horizons, note):
    plt = _plt()
    fig = plt.figure(figsize=(12, 7))
    gs = fig.add_gridspec(2, 2)
    ax_opt, ax_ad, ax_g = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[:, 1])
    _forces(ax_opt, ax_ad, steps, _flag(steps))
    if horizons is not None and len(horizons):
        _grad_norms(ax_g, horizons, note)
    return _finish(fig, steps, horizons)


def plot_fig6(steps: pd.DataFrame, horizons: pd.DataFrame):
    """Fig. 6 (fig5 run): optimised and adaptive forces (LHS); |grad Psi| before/after per horizon (RHS)."""
    return _forces_and_grads(steps, horizons, "fig5")


def plot_fig7(steps: pd.DataFrame, horizons: pd.DataFrame):
    """Fig. 7 (fig7 run): as Fig. 6, with B_u = 1e4 and 100 internal steps."""
    return _forces_and_grads(steps, horizons, "fig7, 100 steps")


PAPER_EIGENVALUES = ((1, 2, 3, 10, 11, 12), (13, 14, 15, 22, 23, 24))
"""The 1-based eigenvalue indices the paper's Fig. 8 shows in its two RHS panels (N = 6, 24 unknowns)."""


def _eig_matrix(horizons) -> np.ndarray:
    rows = [np.asarray(e, float) for e in horizons["eigenvalues"]]
    n = max((r.size for r in rows), default=0)
    M = np.full((len(rows), n), np.nan)
    for i, r in enumerate(rows):
        M[i, :r.size] = r
    return M


def plot_fig8(steps: pd.DataFrame, horizons: pd.DataFrame):
    """Fig. 8 (fig7 run): q'' est/des/def/realised per DoF (LHS); J^T J eigenvalues per horizon (RHS)."""
    fig, axes = _new(2, 2)
    for r, j in enumerate(_dofs(steps)[:2]):
        ax = axes[r, 0]
        for col, lab, kw in ((f"r_est{j}", f"q''Est{j}", dict(color="tab:green")),
                             (f"r_des{j}", f"q''Des{j}", dict(color="tab:orange")),
                             (f"r_def{j}", f"q''Def{j}", dict(color="tab:red", alpha=0.7)),
                             (f"r{j}", f"q''{j}", dict(color="tab:blue", alpha=0.7))):
            if col in steps.columns:
                ax.plot(steps["t"], steps[col], lw=0.7, label=lab, **kw)
        ax.set_ylabel("[m/s^2]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title("The 2nd Time-derivatives in Tracking", fontsize=9)
    axes[1, 0].set_xlabel(_adaptive_note(_flag(steps)))
    if horizons is not None and len(horizons):
        M = _eig_matrix(horizons)
        n = M.shape[1]
        groups = PAPER_EIGENVALUES if n == 24 else (tuple(range(1, n // 2 + 1))[:6], tuple(range(n // 2 + 1, n + 1))[-6:])
        for r, idx in enumerate(groups):
            ax = axes[r, 1]
            for i in idx:
                ax.plot(horizons["horizon"], M[:, i - 1], lw=0.8, label=f"Eigval_{i}")
            ax.set_yscale("symlog", linthresh=1e-3)
            ax.set_ylabel("eigenvalue of J^T J")
            ax.legend(fontsize=6, ncol=2)
            ax.grid(alpha=0.3, which="both")
        axes[0, 1].set_title("Eigenvalues of J^T J (sorted ascending; symlog scale)", fontsize=9)
        axes[1, 1].set_xlabel("Number of horizon")
    return _finish(fig, steps, horizons)


def plot_fig9(steps: pd.DataFrame, horizons: pd.DataFrame):
    """Fig. 9 (fig9 run): adaptive tracking per DoF (LHS); |grad Psi| before/after 21 steps (RHS)."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 7))
    gs = fig.add_gridspec(2, 2)
    ax1, ax2, ax_g = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[:, 1])
    _trajectories([ax1, ax2], steps, ("qN", "q_est", "q"), _flag(steps),
                  "The Nominal, Estimated, and Adaptively Realized Trajectories")
    if horizons is not None and len(horizons):
        _grad_norms(ax_g, horizons, "21 steps")
    return _finish(fig, steps, horizons)


def plot_fig10(steps: pd.DataFrame, horizons: Optional[pd.DataFrame] = None):
    """Fig. 10 (fig9 run): Lagrange multipliers (LHS); optimised and adaptive forces (RHS)."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 7))
    gs = fig.add_gridspec(2, 2)
    ax_l, ax_opt, ax_ad = fig.add_subplot(gs[:, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])
    for j in _dofs(steps):
        if f"lam{j}" in steps.columns:
            ax_l.plot(steps["t"], steps[f"lam{j}"], lw=0.8, label=f"lambdaO{j}")
    ax_l.set_title("The Optimized Lagrange Multipliers", fontsize=9)
    ax_l.set_xlabel(_adaptive_note(_flag(steps)))
    ax_l.set_ylabel("lambda")
    ax_l.legend(fontsize=7)
    ax_l.grid(alpha=0.3)
    _forces(ax_opt, ax_ad, steps, _flag(steps))
    return _finish(fig, steps, horizons)


FIGURES = {
    "fig2": (plot_fig2, ("free_decoupled", "free_coupled"), False),
    "fig3": (plot_fig3, ("free_decoupled", "free_coupled"), False),
    "fig4": (plot_fig4, ("fig4", "fig4_untamed"), False),
    "fig5": (plot_fig5, ("fig5_nonadaptive", "fig5"), False),
    "fig6": (plot_fig6, ("fig5",), True),
    "fig7": (plot_fig7, ("fig7",), True),
    "fig8": (plot_fig8, ("fig7",), True),
    "fig9": (plot_fig9, ("fig9",), True),
    "fig10": (plot_fig10, ("fig9",), True),
}
"""Paper figure -> (helper, scenarios it draws, whether it takes (steps, horizons) of one run).

Two-scenario figures take the two runs' steps (LHS, RHS)."""


def plot_figure(name: str, frames: Frames, run_ids: Mapping[str, str]):
    """Draw paper figure ``name`` from ``frames`` given ``{scenario: run_id}`` for the scenarios it needs."""
    fn, scen, single = FIGURES[name]
    data = []
    for s in scen:
        rid = run_ids[s]
        st, hz = frames.run(rid)
        row = frames.runs[frames.runs["run_id"] == rid]
        if len(row):
            for col in ("scenario", "tracking.adaptive"):
                if col in row.columns:
                    st = st.assign(**{col: row[col].iloc[0]})
        data.append((st.reset_index(drop=True), None if hz is None else hz.reset_index(drop=True)))
    if single:
        return fn(*data[0])
    return fn(*(d[0] for d in data))


# ---------------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------------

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
    p = argparse.ArgumentParser(prog="python -m fpirhc.analysis", description=__doc__.split("\n")[0])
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

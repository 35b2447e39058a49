"""Which reading reproduces the paper? The open choices, ranked by fidelity over the whole space (issues 9, 23).

A *reading* is one value of each key of :data:`READING_KEYS`; its runs are the paper's scenarios under it
(sweeps/readings_full.yaml: the full product; sweeps/readings.yaml and readings_constraint.yaml: the earlier
fractions). Per reading: the fidelity to the paper's figure axes (:mod:`fpirhc.results.fidelity`) per scenario,
overall and per figure quantity (decades off the axis), the paper's claims evaluated on its runs
(:func:`fpirhc.results.claims.evaluate_claims`, the reading's keys taken as the presets'; with the extra runs
of :mod:`fpirhc.results.readings_extra` where they are stored, every claim), and the key ranges (max |F_opt|,
the lambda range, rms against the nominal, fig4's signed delay).

``tracking.target`` takes the values ``scenario`` (the scenario's own target: qOpt for fig4, qRealEst for the
others, as the paper's text names them) and ``predicted`` (the model's one-step prediction, a reading of
qRealEst). The second applies only where the paper names qRealEst: fig4's run stands for both values.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..runs.config import LATER_KEYS, flatten
from ..runs.scenarios import SCENARIOS
from .claims import CONTRADICTED, NOT_MEASURABLE, SUPPORTED, evaluate_claims
from .delays import mean_delay
from .fidelity import INSIDE, MISSING, TOO_LARGE, TOO_SMALL, fidelity_table, with_fidelity

__all__ = ["READING_KEYS", "READING_SCENARIOS", "READINGS_T", "TARGET_OWN", "SPACE", "SPACE_SIZE", "reading_label", "reading_runs", "claims_view",
           "readings_table", "readings_matrix", "plot_readings", "quantity_columns"]

READING_KEYS = ("optimizer.block", "optimizer.rule", "optimizer.warm_start", "chain", "tracking.integral_ref",
                "constraint.scale", "constraint.velocity", "tracking.target")
"""The keys a reading sets (sweeps/readings_full.yaml and readings_full_target.yaml: their full product)."""
READING_SCENARIOS = ("fig4", "fig5", "fig5_nonadaptive", "fig7", "fig9")
READINGS_T = 2.0
"""Simulated time of the readings sweeps [s]."""
TARGET_OWN = "scenario"
"""The reading value of ``tracking.target`` that keeps each scenario's own target."""
SPACE = {"optimizer.block": ("all", "qFl", "dof", "element"), "optimizer.rule": ("transpose", "newton_bounded", "gradient"),
         "optimizer.warm_start": ("none", "shift"), "chain": ("plant", "estimated", "optimized"),
         "tracking.integral_ref": ("track", "nominal"), "constraint.scale": ("acceleration", "position", "force"),
         "constraint.velocity": ("forward", "backward", "central"), "tracking.target": (TARGET_OWN, "predicted")}
"""The values of each key in the full product (sweeps/readings_full.yaml with tracking.target the scenario's,
sweeps/readings_full_target.yaml with ``predicted``): 2,592 readings. The rule's directions are those taken
with Dineva's bounded step (``newton`` and ``lm`` step unbounded, and newton overflows in fig9's first horizon;
shooting and ipopt converge each horizon instead of iterating a fixed point)."""
SPACE_SIZE = int(np.prod([len(v) for v in SPACE.values()]))
_TARGET = "tracking.target"


def reading_label(keys, values) -> str:
    """'block=all rule=transpose ...': the short names of the keys with their values."""
    return " ".join(f"{k.split('.')[-1]}={v}" for k, v in zip(keys, values))


def _own_target(scenario: str) -> str:
    return str(SCENARIOS[scenario].tracking.target)


def reading_runs(runs: pd.DataFrame, T=READINGS_T) -> pd.DataFrame:
    """The runs of the readings: the scenarios of :data:`READING_SCENARIOS` at ``T`` that differ from their
    preset in the reading keys at most, the keys as strings (``tracking.target`` as :data:`TARGET_OWN` where it
    is the scenario's own), a scenario that tracks qOpt repeated for every alternative target value."""
    keys = [k for k in READING_KEYS if k in runs.columns]
    sel = runs[runs["scenario"].astype(str).isin(READING_SCENARIOS)] if len(runs) else runs
    if T is not None and "T" in sel:
        sel = sel[np.isclose(pd.to_numeric(sel["T"], errors="coerce"), T)]
    if not len(sel):
        return sel
    ok = []
    presets = {s: flatten(SCENARIOS[s]) for s in READING_SCENARIOS}
    for _, r in sel.iterrows():
        want = presets[str(r["scenario"])]
        ok.append(all(k in keys or k == "T" or k not in r or _eq(r[k], v) for k, v in want.items()))
    sel = sel[np.asarray(ok, bool)]
    # a key added to the schema later is missing (nan) in rows stored before it: those ran its default
    sel = sel.assign(**{k: sel[k].where(sel[k].notna(), LATER_KEYS.get(k)).astype(str) for k in keys})
    if _TARGET not in keys or not len(sel):
        return sel
    own = sel["scenario"].astype(str).map(_own_target)
    applies = own == "estimated"  # the alternative targets are readings of qRealEst only
    sel = sel[applies | (sel[_TARGET] == own)]
    own = own.loc[sel.index]
    sel = sel.assign(**{_TARGET: sel[_TARGET].where(sel[_TARGET] != own, TARGET_OWN)})
    others = sorted(set(sel.loc[applies.loc[sel.index], _TARGET]) - {TARGET_OWN})
    fixed = sel[~applies.loc[sel.index]]
    extra = [fixed.assign(**{_TARGET: v}) for v in others]
    return pd.concat([sel, *extra], ignore_index=True) if extra else sel.reset_index(drop=True)


def _eq(a, b) -> bool:
    if isinstance(b, (list, tuple)):
        try:
            return bool(np.allclose(np.asarray(a, float), np.asarray(b, float)))
        except (TypeError, ValueError):
            return False
    if isinstance(b, bool):
        return str(a).lower() == str(b).lower()
    if isinstance(b, (int, float)):
        try:
            return math.isclose(float(a), float(b), rel_tol=1e-12)
        except (TypeError, ValueError):
            return False
    return str(a) == str(b)


def _absmax(r, sig):
    v = [abs(float(r.get(f"{p}_{sig}", np.nan))) for p in ("min", "max")]
    return float(np.nanmax(v)) if np.any(np.isfinite(v)) else float("nan")


def quantity_columns(table: pd.DataFrame) -> list[str]:
    """The per-quantity columns of a readings table: ``dec <figure>: <quantity>`` (log10 of the run's extent
    over the axis', signed: negative too small)."""
    return [c for c in table.columns if str(c).startswith("dec ")]


_CLAIM_KEYS = ("scenario", "T", "horizon", "horizon_dt", "tracking.t_switch", "optimizer.rule", "tracking.mode",
               "q0_offset")
"""The config columns that tell a reading's runs apart for the claims (the rest of a reading's config is its keys
and the presets')."""
_CLAIM_METRICS = ("run_id", "status", "error", "t_end", "rms_error", "grad_ratio_median", "grad_before_median",
                  "grad_after_median", "grad_reduced_fraction", "eig_span_decades", "eig_max", "eig_min", "max_abs_F")
"""The runs columns the claims read (with every ``delay_q*``); the view keeps only these (a runs row has some
hundred columns, and selecting rows of a wide frame is what made the claims slow)."""


def claims_view(rows: pd.DataFrame) -> pd.DataFrame:
    """A reading's runs as the claims select them: the metrics and only the config columns of :data:`_CLAIM_KEYS`,
    ``optimizer.rule`` at the presets' value except where it is ``shooting`` (the converged optimum stays
    itself). Every row must be of one reading (:func:`reading_runs`, :func:`fpirhc.results.readings_extra.extra_rows`):
    the other keys are dropped, so :func:`fpirhc.results.claims.evaluate_claims` takes them as the presets'."""
    keep = set(_CLAIM_KEYS) | set(_CLAIM_METRICS)
    out = rows[[c for c in rows.columns if c in keep or str(c).startswith("delay_q")]]
    if "optimizer.rule" in out.columns:
        rule = out["optimizer.rule"].astype(str)
        out = out.assign(**{"optimizer.rule": rule.where(rule == "shooting", str(SCENARIOS["fig9"].optimizer.rule))})
    return out


def _narrow(frame: pd.DataFrame, keys) -> pd.DataFrame:
    """Only the columns the table and the claims read, as plain numpy columns (row selections on the store's
    wide arrow-backed frame cost milliseconds each, and a reading makes a hundred)."""
    keep = set(keys) | set(_CLAIM_KEYS) | set(_CLAIM_METRICS) | {"fidelity_score", "min_F_opt", "max_F_opt",
                                                                  "min_lam", "max_lam"}
    cols = [c for c in frame.columns if c in keep or str(c).startswith("delay_q")]
    return pd.DataFrame({c: (frame[c].to_numpy() if isinstance(frame[c].dtype, pd.ArrowDtype) else frame[c])
                         for c in cols}, index=frame.index)


def readings_table(runs: pd.DataFrame, T=READINGS_T, extra=None, only=None) -> tuple[pd.DataFrame, dict]:
    """(one row per reading, ranked by fidelity then claims supported; {reading label: its claims table}).

    Columns: the keys, ``fidelity`` (mean over the scenarios of the fraction of figure quantities inside),
    ``fidelity_<scenario>``, ``status_<scenario>``, ``dec <figure>: <quantity>`` (decades off the axis),
    ``misses`` (the quantities outside, with their decades), ``complete`` (every scenario's run stored: the
    incomplete rank after the complete ones, their fidelity is over fewer scenarios), ``claims_supported`` / ``claims_contradicted``
    / ``claims_measured`` over the claims its runs measure, the key ranges. ``extra``: a callable
    ``extra(values) -> DataFrame`` of the reading's extra runs (:func:`fpirhc.results.readings_extra.extra_rows`)
    joined to its claims; the claims then count every claim those runs measure. ``only``: a set of value tuples
    (in the order of the keys present): the table of those readings only. The claims of a reading with some
    scenario not run are not evaluated (its counts are nan): it stays out of the effects and the answer.
    """
    sel = reading_runs(runs, T)
    keys = [k for k in READING_KEYS if k in sel.columns]
    rows, claims = [], {}
    if not len(sel) or not keys:
        return pd.DataFrame(columns=["reading", "fidelity"]), claims
    sel = with_fidelity(sel)
    ft = fidelity_table(sel.drop_duplicates("run_id"))
    sel = _narrow(sel, keys)
    ft = ft.assign(q="dec " + ft["figure"] + ": " + ft["quantity"])
    dec = ft.pivot_table(index="run_id", columns="q", values="decades", aggfunc="first", sort=False)
    verdict = ft.pivot_table(index="run_id", columns="q", values="verdict", aggfunc="first", sort=False)
    qcols = list(dict.fromkeys(ft["q"]))
    for values, g in sel.groupby(keys, sort=False):
        values = values if isinstance(values, tuple) else (values,)
        if only is not None and tuple(map(str, values)) not in only:
            continue
        label = reading_label(keys, values)
        row = {"reading": label, **dict(zip(keys, values))}
        scores = {}
        byscen = {s: (g[g["scenario"] == s].iloc[0] if (g["scenario"] == s).any() else None) for s in READING_SCENARIOS}
        for s, r in byscen.items():
            scores[s] = float(r["fidelity_score"]) if r is not None and pd.notna(r.get("fidelity_score")) else np.nan
            row[f"fidelity_{s}"] = scores[s]
            row[f"status_{s}"] = str(r["status"]) if r is not None else "missing"
        fin = [v for v in scores.values() if np.isfinite(v)]
        row["fidelity"] = float(np.mean(fin)) if fin else np.nan
        misses = [f"{s} not run" for s, r in byscen.items() if r is None]
        for q in qcols:
            rid = next((str(r["run_id"]) for r in byscen.values() if r is not None and str(r["run_id"]) in dec.index
                        and pd.notna(dec.loc[str(r["run_id"])].get(q))), None)
            row[q] = float(dec.loc[rid, q]) if rid is not None else np.nan
            if rid is not None and verdict.loc[rid, q] != INSIDE:
                misses.append(f"{q[4:]} {row[q]:+.1f}" if np.isfinite(row[q]) else f"{q[4:]} {verdict.loc[rid, q]}")
        row["misses"] = "; ".join(misses)
        row["complete"] = all(r is not None for r in byscen.values())
        f9, f4 = byscen["fig9"], byscen["fig4"]
        row.update(max_abs_F_opt_fig9=_absmax(f9, "F_opt") if f9 is not None else np.nan,
                   lambda_fig9=(f"{float(f9.get('min_lam', np.nan)):.3g} .. {float(f9.get('max_lam', np.nan)):.3g}"
                                if f9 is not None else "-"),
                   rms_fig9=float(f9.get("rms_error", np.nan)) if f9 is not None else np.nan,
                   delay_fig4=mean_delay(f4) if f4 is not None else np.nan,
                   delay_q1_fig4=float(f4.get("delay_q1", np.nan)) if f4 is not None else np.nan,
                   delay_q2_fig4=float(f4.get("delay_q2", np.nan)) if f4 is not None else np.nan,
                   rms_fig4=float(f4.get("rms_error", np.nan)) if f4 is not None else np.nan)
        # the paper's claims on this reading's runs: its keys become the presets' values
        if not row["complete"]:
            row.update(base_supported=np.nan, base_measured=np.nan, claims_supported=np.nan,
                       claims_contradicted=np.nan, claims_measured=np.nan)
            rows.append(row)
            continue
        more = extra(dict(zip(keys, values))) if extra is not None else None
        base = claims_view(g)
        c = evaluate_claims(base, T)
        row["base_supported"] = int((c["verdict"] == SUPPORTED).sum())
        row["base_measured"] = int((c["verdict"] != NOT_MEASURABLE).sum())
        if more is not None and len(more):
            c = evaluate_claims(pd.concat([base, claims_view(more)], ignore_index=True), T)
        claims[label] = c
        row["claims_supported"] = int((c["verdict"] == SUPPORTED).sum())
        row["claims_contradicted"] = int((c["verdict"] == CONTRADICTED).sum())
        row["claims_measured"] = int((c["verdict"] != NOT_MEASURABLE).sum())
        rows.append(row)
    if not rows:
        return pd.DataFrame(columns=["reading", "fidelity", "complete"]), claims
    table = pd.DataFrame(rows).sort_values(["complete", "fidelity", "base_supported", "reading"],
                                           ascending=[False, False, False, True], kind="stable")
    return table.reset_index(drop=True), claims


def readings_matrix(runs: pd.DataFrame, T=READINGS_T) -> pd.DataFrame:
    """Readings x figure quantities: the verdict of each (the figure's colours)."""
    sel = reading_runs(runs, T)
    keys = [k for k in READING_KEYS if k in sel.columns]
    t = fidelity_table(sel.drop_duplicates("run_id")) if len(sel) else pd.DataFrame()
    if not len(t) or not keys:
        return pd.DataFrame()
    t = t.assign(q=t["figure"] + ": " + t["quantity"])
    lab = sel[["run_id", *keys]].astype(str)
    lab = lab.assign(reading=[reading_label(keys, v) for v in lab[keys].itertuples(index=False)])
    t = t.merge(lab[["run_id", "reading"]], on="run_id")
    return t.pivot_table(index="reading", columns="q", values="verdict", aggfunc="first", sort=False)


def plot_readings(matrix: pd.DataFrame, path, top: int = 30) -> None:
    """A grid readings x quantities, coloured inside / too small / too large / missing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    codes = {TOO_SMALL: 0, INSIDE: 1, TOO_LARGE: 2, MISSING: 3}
    m = matrix.head(top)
    val = m.apply(lambda col: col.map(lambda v: codes.get(v, 3))).to_numpy(float)
    fig, ax = plt.subplots(figsize=(2 + 0.35 * max(1, m.shape[1]), 1.5 + 0.28 * max(1, m.shape[0])))
    ax.imshow(val, cmap=ListedColormap(["tab:blue", "tab:green", "tab:red", "0.85"]), vmin=0, vmax=3, aspect="auto")
    ax.set_xticks(range(m.shape[1]), m.columns, rotation=75, ha="right", fontsize=6)
    ax.set_yticks(range(m.shape[0]), m.index, fontsize=6)
    ax.set_title("readings x the paper's figure quantities: green inside, blue too small, red too large, grey "
                 "missing", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

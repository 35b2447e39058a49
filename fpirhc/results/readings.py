"""Which reading reproduces the paper? The open choices of ``sweeps/readings.yaml``, ranked by fidelity.

A *reading* is one value of each key of :data:`READING_KEYS`; its runs are the paper's scenarios under it. Per
reading: the fidelity to the paper's figure axes (:mod:`fpirhc.results.fidelity`) per scenario and overall,
the paper's claims evaluated on its runs (:func:`fpirhc.results.claims.evaluate_claims`, the reading's keys
taken as the presets'), and the key ranges (max |F_opt|, the lambda range, rms against the nominal, delay).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..runs.config import LATER_KEYS, flatten
from ..runs.scenarios import SCENARIOS
from .claims import CONTRADICTED, SUPPORTED, evaluate_claims
from .fidelity import INSIDE, MISSING, TOO_LARGE, TOO_SMALL, fidelity_table, with_fidelity
from .summary import format_markdown

__all__ = ["READING_KEYS", "READING_SCENARIOS", "READINGS_T", "readings_table", "readings_matrix",
           "readings_markdown", "plot_readings"]

READING_KEYS = ("optimizer.block", "optimizer.rule", "optimizer.warm_start", "chain", "tracking.integral_ref",
                "constraint.scale", "constraint.velocity")
"""The keys a reading sets (sweeps/readings.yaml varies the first four, sweeps/readings_constraint.yaml the
last two with the rule)."""
READING_SCENARIOS = ("fig4", "fig5", "fig5_nonadaptive", "fig7", "fig9")
READINGS_T = 2.0
"""Simulated time of the readings sweep [s]."""


def _reading_runs(runs: pd.DataFrame, T) -> pd.DataFrame:
    keys = [k for k in READING_KEYS if k in runs.columns]
    sel = runs[runs["scenario"].astype(str).isin(READING_SCENARIOS)]
    if T is not None and "T" in sel:
        sel = sel[np.isclose(pd.to_numeric(sel["T"], errors="coerce"), T)]
    # only runs that differ from their preset in the reading keys (and T) at most
    ok = []
    for _, r in sel.iterrows():
        want = flatten(SCENARIOS[str(r["scenario"])])
        same = all(k in keys or k == "T" or k not in r or _eq(r[k], v) for k, v in want.items())
        ok.append(same)
    sel = sel[np.asarray(ok, bool)] if len(sel) else sel
    # a key added to the schema later is missing (nan) in rows stored before it: those ran its default
    return sel.assign(**{k: sel[k].where(sel[k].notna(), LATER_KEYS.get(k)).astype(str) for k in keys})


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


def readings_table(runs: pd.DataFrame, T=READINGS_T) -> tuple[pd.DataFrame, dict]:
    """(one row per reading, ranked by fidelity; {reading label: its claims table})."""
    sel = with_fidelity(_reading_runs(runs, T))
    keys = [k for k in READING_KEYS if k in sel.columns]
    rows, claims = [], {}
    if not len(sel) or not keys:
        return pd.DataFrame(columns=["reading", "fidelity"]), claims
    defaults = {k: v for k, v in flatten(SCENARIOS["fig9"]).items() if k in keys}
    for values, g in sel.groupby(keys, sort=False):
        values = values if isinstance(values, tuple) else (values,)
        label = " ".join(f"{k.split('.')[-1]}={v}" for k, v in zip(keys, values))
        row = {"reading": label, **dict(zip(keys, values))}
        scores = {}
        for s in READING_SCENARIOS:
            r = g[g["scenario"] == s]
            r = r.iloc[0] if len(r) else None
            scores[s] = float(r["fidelity_score"]) if r is not None and pd.notna(r.get("fidelity_score")) else np.nan
            row[f"fidelity_{s}"] = scores[s]
            row[f"status_{s}"] = str(r["status"]) if r is not None else "missing"
        row["fidelity"] = float(np.nanmean([v for v in scores.values() if np.isfinite(v)])) if any(
            np.isfinite(v) for v in scores.values()) else np.nan
        f9 = g[g["scenario"] == "fig9"]
        f9 = f9.iloc[0] if len(f9) else {}
        f4 = g[g["scenario"] == "fig4"]
        f4 = f4.iloc[0] if len(f4) else {}
        row.update(max_abs_F_opt_fig9=_absmax(f9, "F_opt") if len(f9) else np.nan,
                   lambda_fig9=(f"{float(f9.get('min_lam', np.nan)):.3g} .. {float(f9.get('max_lam', np.nan)):.3g}"
                                if len(f9) else "-"),
                   rms_fig9=float(f9.get("rms_error", np.nan)) if len(f9) else np.nan,
                   delay_fig4=float(np.nanmean([abs(float(f4.get(f"delay_q{j}", np.nan))) for j in (1, 2)]))
                   if len(f4) else np.nan,
                   rms_fig4=float(f4.get("rms_error", np.nan)) if len(f4) else np.nan)
        # the paper's claims on this reading's runs: its keys become the presets' values
        as_presets = g.assign(**{k: str(defaults.get(k)) for k in keys}) if defaults else g
        c = evaluate_claims(as_presets, T)
        claims[label] = c
        row["claims_supported"] = int((c["verdict"] == SUPPORTED).sum())
        row["claims_contradicted"] = int((c["verdict"] == CONTRADICTED).sum())
        rows.append(row)
    table = pd.DataFrame(rows).sort_values(["fidelity", "claims_supported"], ascending=False, kind="stable")
    return table.reset_index(drop=True), claims


def readings_matrix(runs: pd.DataFrame, T=READINGS_T) -> pd.DataFrame:
    """Readings x figure quantities: the verdict of each (the figure's colours)."""
    sel = _reading_runs(runs, T)
    keys = [k for k in READING_KEYS if k in sel.columns]
    t = fidelity_table(sel)
    if not len(t) or not keys:
        return pd.DataFrame()
    lab = sel.set_index("run_id")[keys].astype(str).apply(
        lambda r: " ".join(f"{k.split('.')[-1]}={v}" for k, v in r.items()), axis=1)
    t = t.assign(reading=t["run_id"].map(lab), q=t["figure"] + ": " + t["quantity"])
    return t.pivot_table(index="reading", columns="q", values="verdict", aggfunc="first", sort=False)


def readings_markdown(table: pd.DataFrame, claims: dict, top: int = 10, T: float = READINGS_T) -> str:
    """readings.md: the ranking, what the best readings reproduce, and the claims no reading reproduces."""
    if not len(table):
        return "# Which reading reproduces the paper?\n\nNo runs of sweeps/readings.yaml in the store.\n"
    cols = ["reading", "fidelity"] + [f"fidelity_{s}" for s in READING_SCENARIOS] + [
        "claims_supported", "claims_contradicted", "max_abs_F_opt_fig9", "lambda_fig9", "rms_fig9", "delay_fig4"]
    lines = ["# Which reading reproduces the paper?\n",
             f"{len(table)} readings of `sweeps/readings.yaml` and `sweeps/readings_constraint.yaml` (T = {T:g} s), "
             "ranked by their fidelity to the "
             "paper's figure axes (the fraction of the quantities the figures show whose range is within half a "
             "decade of the axis, averaged over the scenarios), then by the claims they support.\n",
             format_markdown(table[[c for c in cols if c in table.columns]].head(top)), ""]
    lines += _constraint_section(table)
    best = table.iloc[0]["reading"]
    c = claims.get(best)
    if c is not None:
        lines += [f"## The best reading ({best}) and the paper's claims\n",
                  format_markdown(c[["claim", "value", "verdict"]]), ""]
    never, unmeasured = [], []
    names = next(iter(claims.values()))["claim"] if claims else []
    for name in names:
        verdicts = [cl.set_index("claim")["verdict"].get(name) for cl in claims.values()]
        n_sup, n_con = sum(v == SUPPORTED for v in verdicts), sum(v == CONTRADICTED for v in verdicts)
        if n_sup == 0 and n_con == 0:
            unmeasured.append(name)
        elif n_sup == 0:
            never.append(f"- {name}: contradicted by {n_con} of {len(verdicts)} readings, supported by none")
    lines += ["## What no reading reproduces\n", *(never or ["- every claim the readings measure is supported by "
                                                             "some reading"]), ""]
    if unmeasured:
        lines += ["Not measured by the readings sweep (its runs lack what these claims compare): "
                  + "; ".join(unmeasured) + ".", ""]
    return "\n".join(lines)


def _constraint_section(table: pd.DataFrame) -> list:
    """The readings of sweeps/readings_constraint.yaml (the constraint's keys x the rule, the others at their
    defaults), with fig4's delay and error: the place the paper blames for Fig. 4's delay."""
    keys = ("constraint.scale", "constraint.velocity")
    if not all(k in table.columns for k in keys):
        return []
    rest = {k: str(LATER_KEYS[k]) for k in ("optimizer.block", "optimizer.warm_start", "chain", "tracking.integral_ref")
            if k in table.columns}
    sel = table[np.logical_and.reduce([table[k] == v for k, v in rest.items()])] if rest else table
    sel = sel[sel["optimizer.rule"].isin(["transpose", "newton_bounded"])] if "optimizer.rule" in sel else sel
    if sel[list(keys)].drop_duplicates().shape[0] < 2:
        return []
    cols = ["constraint.velocity", "constraint.scale", "optimizer.rule", "fidelity", "fidelity_fig5", "fidelity_fig9",
            "delay_fig4", "rms_fig4", "rms_fig9", "max_abs_F_opt_fig9", "lambda_fig9", "claims_supported",
            "claims_contradicted"]
    sel = sel.sort_values(["constraint.velocity", "constraint.scale", "optimizer.rule"])
    return ["## The constraint's readings (`sweeps/readings_constraint.yaml`)\n",
            "The difference that feeds the model's velocity and the residual's units, with the paper's step "
            "direction and the best reading's, the other keys at their defaults. `delay_fig4` and `rms_fig4` are "
            "fig4's tracking of the nominal (the paper: \"an accumulated delay ... partly might be caused by the "
            "finite element approximation of the 2nd time-derivatives in the constraints\").\n",
            format_markdown(sel[[c for c in cols if c in sel.columns]]), ""]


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

"""The paper's tables, computed from the stored runs: table1.md, results.md / results.csv, comparison.md.

:func:`table1_markdown` (the parameters the runs used), :func:`results_table` and :func:`results_markdown`
(one row per scenario, the extra runs of the claims, the step-rule runs), :func:`step_numbers` (numbers read
from one run's stored steps), :func:`comparison_table` (figure by figure, the paper next to this run).
:mod:`fpirhc.results.paper` writes them.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import pandas as pd

from ..method import _ipopt
from ..runs.simulate import build
from .claims import EXTRA_RUNS, _num
from .figures import _eig_matrix
from .load import Frames, run_config, select_run
from .summary import _fmt, format_markdown

__all__ = ["RULES", "SHOOTING_ITERATIONS", "rule_overrides", "RULE_RUNS", "RESULT_COLUMNS", "STEP_COLUMNS",
           "PAPER_TABLE1", "UNITS", "table1_markdown", "step_numbers", "results_table", "results_markdown",
           "PAPER_REPORTS", "comparison_table"]

RULES = ("transpose", "newton", "lm", "shooting") + (("ipopt",) if _ipopt.available() else ())
"""Step rules of the step-rule table: the FPI rules, fpirhc's converging shooting Newton, and ``ipopt`` (the
converged reference) when casadi is installed."""

SHOOTING_ITERATIONS = 50
"""Newton-step cap of the shooting runs (the presets' 1 or 21 FPI steps are not a shooting budget)."""


def rule_overrides(rule: str) -> dict:
    """The overrides of a step-rule run: the rule, and for shooting its iteration cap."""
    if rule == "transpose":  # the presets' own rule
        return {}
    return {"optimizer.rule": rule, **({"optimizer.iterations": SHOOTING_ITERATIONS} if rule == "shooting" else {})}


RULE_RUNS = tuple((s, r) for s in ("fig5", "fig9") for r in RULES)
"""(scenario, optimizer.rule) pairs of the step-rule table in results.md."""

RESULT_COLUMNS = ("scenario", "run_id", "status", "T", "horizon", "optimizer.rule", "optimizer.iterations",
                  "tracking.target", "tracking.adaptive", "n_horizons", "t_end", "rms_error", "rms_error_q1",
                  "rms_error_q2", "max_error_q1", "max_error_q2", "delay_q1", "delay_q2", "max_abs_F1",
                  "max_abs_F2", "grad_before_median", "grad_after_median", "grad_ratio_median",
                  "grad_reduced_fraction", "eig_min", "eig_max", "eig_span_decades", "optimizer_nonfinite")
"""results.csv columns from the runs table (no wall time: the tables must be reproducible)."""

STEP_COLUMNS = ("max_abs_F_opt", "max_abs_F_applied", "rms_F_applied", "lam_min", "lam_max", "rms_q_minus_qtrack",
                "rms_qest_minus_qN", "rms_q_minus_qN", "grad_before_max", "grad_after_max")
"""results.csv columns computed from the stored steps / horizons of each run."""

PAPER_TABLE1 = {  # the paper's Table 1 as printed (text extraction): exact value, approximate factor
    "m1": (1.0, 0.5), "m2": (2.0, 1.2), "k1": (10.0, 1.2), "k2": (15.0, 0.8), "L10": (5.0, 1.3),
    "L20": (3.0, 0.9), "b1": (1.2, 1.2), "b2": (1.3, 1.2), "a1": (0.4, 0.5), "a2": (0.5, 1.2),
    "sigma": (1.2, 1.2), "k12": (16.0, 1.1), "L12": (None, None),
}
"""Reference values typed from the paper (not results), shown next to what the runs used."""

UNITS = {"m": "kg", "k": "N/m", "L0": "m", "b": "N s/m", "a": "m", "sigma": "-", "k12": "N m^-sigma", "L12": "m"}


# ---------------------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------------------

def _param_rows(exact, approx) -> list[dict]:
    rows = []
    for name in ("m", "k", "L0", "b", "a"):
        ev, av = getattr(exact, name), getattr(approx, name)
        for j, (e, a) in enumerate(zip(ev, av), start=1):
            key = f"{name}{j}" if name != "L0" else f"L{j}0"
            ref = PAPER_TABLE1.get(key, (None, None))
            rows.append(dict(parameter=key, unit=UNITS[name], exact=e, approximate=a,
                             factor=(a / e) if e else float("nan"), paper_exact=ref[0], paper_factor=ref[1]))
    for name in ("sigma", "k12", "L12"):
        e, a = getattr(exact, name), getattr(approx, name)
        ref = PAPER_TABLE1.get(name, (None, None))
        rows.append(dict(parameter=name, unit=UNITS[name], exact=e, approximate=a,
                         factor=(a / e) if e else float("nan"), paper_exact=ref[0], paper_factor=ref[1]))
    return rows


def table1_markdown(runs: pd.DataFrame, selected: dict) -> str:
    """table1.md: the parameters each group of runs actually used (from ``build(config).exact/.model``)."""
    groups: dict = {}
    for s, row in selected.items():
        if row is None:
            continue
        comp = build(run_config(row))
        key = (comp.exact.params, comp.model.params)
        groups.setdefault(key, []).append(s)
    out = ["# Table 1: exact and approximate model parameters actually used\n",
           "Built from each stored run's configuration with `fpirhc.runs.simulate.build(cfg).exact.params` / "
           "`.model.params`. `factor` = approximate / exact; `paper_*` are the values printed in the paper's "
           "Table 1 (text extraction; L12 is not given there).\n"]
    for (exact, approx), scen in groups.items():
        out.append(f"\n## Used by: {', '.join(scen)}\n")
        out.append(format_markdown(pd.DataFrame(_param_rows(exact, approx))))
    return "\n".join(out)


def step_numbers(steps: Optional[pd.DataFrame], horizons: Optional[pd.DataFrame]) -> dict:
    """Numbers read from one run's stored steps / horizons (see :data:`STEP_COLUMNS`)."""
    nan = float("nan")
    out = {k: nan for k in STEP_COLUMNS}
    if steps is None or not len(steps):
        return out
    dofs = sorted({int(c[1:]) for c in steps.columns if c[:1] == "q" and c[1:].isdigit()})

    def cols(prefix):
        return [f"{prefix}{j}" for j in dofs if f"{prefix}{j}" in steps.columns]

    def absmax(prefix):
        c = cols(prefix)
        return float(np.nanmax(np.abs(steps[c].to_numpy(float)))) if c else nan

    def rms_diff(a, b):
        ca, cb = cols(a), cols(b)
        if not ca or len(ca) != len(cb):
            return nan
        d = steps[ca].to_numpy(float) - steps[cb].to_numpy(float)
        return float(np.sqrt(np.nanmean(d * d)))

    out["max_abs_F_opt"] = absmax("F_opt")
    out["max_abs_F_applied"] = absmax("F")
    if cols("F"):
        f = steps[cols("F")].to_numpy(float)
        out["rms_F_applied"] = float(np.sqrt(np.nanmean(f * f)))
    if cols("lam"):
        lam = steps[cols("lam")].to_numpy(float)
        out["lam_min"], out["lam_max"] = float(np.nanmin(lam)), float(np.nanmax(lam))
    out["rms_q_minus_qtrack"] = rms_diff("q", "q_track")
    out["rms_qest_minus_qN"] = rms_diff("q_est", "qN")
    out["rms_q_minus_qN"] = rms_diff("q", "qN")
    if horizons is not None and len(horizons):
        out["grad_before_max"] = float(np.nanmax(horizons["grad_before"].to_numpy(float)))
        out["grad_after_max"] = float(np.nanmax(horizons["grad_after"].to_numpy(float)))
    return out


def _rounded(v):
    """Values for the csv: floats to 10 significant digits, so tiny platform noise cannot flip the file."""
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if not np.isfinite(v) or v == 0 else float(f"{v:.10g}")
    if isinstance(v, np.generic):
        return v.item()
    return v


def results_table(frames: Frames, selected: dict) -> pd.DataFrame:
    """One row per scenario: the summary metrics of the runs table and :func:`step_numbers`."""
    rows = []
    for s, row in selected.items():
        r = {c: None for c in (*RESULT_COLUMNS, *STEP_COLUMNS)}
        r["scenario"] = s
        if row is not None:
            for c in RESULT_COLUMNS:
                if c in row.index:
                    r[c] = row[c]
            r.update(step_numbers(*frames.run(row["run_id"])))
        else:
            r["status"] = "missing"
        rows.append({k: _rounded(v) for k, v in r.items()})
    return pd.DataFrame(rows)


def _extra_rows(runs, T) -> pd.DataFrame:
    rows = []
    for s, ov in EXTRA_RUNS:
        row = select_run(runs, s, T, **ov)
        r = {"scenario": s, "override": " ".join(f"{k}={v:g}" for k, v in ov.items())}
        for c in ("run_id", "status", "T", "horizon", "t_end", "rms_error", "delay_q1", "delay_q2",
                  "grad_ratio_median", "max_abs_F"):
            r[c] = _rounded(row[c]) if row is not None and c in row.index else None
        if row is None:
            r["status"] = "missing"
        rows.append(r)
    return pd.DataFrame(rows)


def _rule_rows(frames: Frames, runs, T) -> pd.DataFrame:
    rows = []
    for s, rule in RULE_RUNS:
        row = select_run(runs, s, T, **rule_overrides(rule))
        r = {"scenario": s, "optimizer.rule": rule}
        for c in ("run_id", "status", "rms_error", "grad_ratio_median"):
            r[c] = _rounded(row[c]) if row is not None and c in row.index else None
        if row is None:
            r["status"] = "missing"
        nums = step_numbers(*frames.run(str(row["run_id"]))) if row is not None and frames.steps is not None \
            else step_numbers(None, None)
        for c in ("max_abs_F_opt", "rms_qest_minus_qN", "rms_q_minus_qtrack"):
            r[c] = _rounded(nums[c])
        rows.append(r)
    return pd.DataFrame(rows)


def results_markdown(results: pd.DataFrame, extra: pd.DataFrame, rules: Optional[pd.DataFrame] = None) -> str:
    main = ["scenario", "run_id", "status", "T", "horizon", "rms_error", "rms_error_q1", "rms_error_q2",
            "delay_q1", "delay_q2", "max_abs_F1", "max_abs_F2", "grad_before_median", "grad_after_median",
            "grad_ratio_median", "eig_span_decades"]
    steps = ["scenario", *STEP_COLUMNS]
    return "\n".join([
        "# Results: one row per paper scenario\n",
        "Summary metrics from the store's runs table (errors and delays against the nominal trajectory qN; "
        "delay by cross-correlation, positive = lagging; |grad Psi| medians over horizons).\n",
        format_markdown(results[main]),
        "\n## From the stored steps and horizons\n",
        "max |F_opt| and max |F| applied [N]; the range of the Lagrange multipliers; RMS [m] of realised minus "
        "tracked trajectory (q - q_track), of estimated minus nominal (q_est - qN) and of realised minus nominal "
        "(q - qN); the largest |grad Psi| before and after the iteration.\n",
        format_markdown(results[steps]),
        "\n## Additional runs for the claims\n",
        format_markdown(extra),
        *([] if rules is None else [
            "\n## The step rules on fig5 and fig9\n",
            "Are the tiny optimised forces a property of the paper's transpose rule? The FPI rules (transpose, "
            "newton) and lm at the preset's iteration count, and (with casadi installed) ipopt, the horizon solved "
            "to convergence. max |F_opt| [N], RMS [m] of the estimated trajectory against the nominal and of the "
            "realised against the tracked one.\n",
            format_markdown(rules)]),
    ])


# ---------------------------------------------------------------------------------------------------------
# figure-by-figure comparison with what the paper shows
# ---------------------------------------------------------------------------------------------------------

# (figure, quantity, what the paper's figure shows (its axis ranges, or its words), scenario, how to measure it)
# kinds: ("range", column prefix, dof) over steps; ("hrange", column) over horizons; ("eig", indices);
# ("runs", column) from the runs row; ("count",) number of horizons.
PAPER_REPORTS = (
    ("fig2", "q1 range, decoupled [m]", "axis -6 .. 0", "free_decoupled", ("range", "q", 1)),
    ("fig2", "q2 range, decoupled [m]", "axis 0 .. 5", "free_decoupled", ("range", "q", 2)),
    ("fig2", "q1 range, coupled [m]", "axis -6 .. 0", "free_coupled", ("range", "q", 1)),
    ("fig2", "q2 range, coupled [m]", "axis 0 .. 6", "free_coupled", ("range", "q", 2)),
    ("fig3", "q1' range, decoupled [m/s]", "axis -5 .. 5", "free_decoupled", ("range", "d1q", 1)),
    ("fig3", "q2' range, decoupled [m/s]", "axis -5 .. 5", "free_decoupled", ("range", "d1q", 2)),
    ("fig3", "q1' range, coupled [m/s]", "axis -10 .. 5", "free_coupled", ("range", "d1q", 1)),
    ("fig3", "q2' range, coupled [m/s]", "axis -5 .. 15", "free_coupled", ("range", "d1q", 2)),
    ("fig4", "rms q - qN, tamed [m]", "'an accumulated delay was produced'", "fig4", ("runs", "rms_error")),
    ("fig4", "delay q1 / q2, tamed [s]", "a lag (no number in the text)", "fig4", ("runs", "delay_q1", "delay_q2")),
    ("fig4", "rms q - qN, untamed [m]", "'practically the same result'", "fig4_untamed", ("runs", "rms_error")),
    ("fig4", "max |F| applied, tamed [N]", "not shown", "fig4", ("absmax", "F")),
    ("fig5", "rms q - qN, non-adaptive [m]", "LHS panel (no number in the text)", "fig5_nonadaptive", ("runs", "rms_error")),
    ("fig5", "rms q - qN, adaptive [m]", "RHS: 'significance of ... the adaptive dynamic tracking'", "fig5", ("runs", "rms_error")),
    ("fig5", "q1 range, adaptive [m]", "axis -8 .. 0", "fig5", ("range", "q", 1)),
    ("fig6", "F_opt range [N]", "axis -0.2 .. 0.2", "fig5", ("range2", "F_opt")),
    ("fig6", "F applied (F_Ad) range [N]", "axis -100 .. 400", "fig5", ("range2", "F")),
    ("fig6", "|grad Psi| before, max [1e6]", "axis 0 .. 8", "fig5", ("hmax", "grad_before")),
    ("fig6", "|grad Psi| after, max [1e6]", "below 'before' (reduced)", "fig5", ("hmax", "grad_after")),
    ("fig6", "number of horizons", "axis 0 .. 1600", "fig5", ("count",)),
    ("fig7", "F_opt range [N]", "axis -2 .. 4", "fig7", ("range2", "F_opt")),
    ("fig7", "F applied range [N]", "axis -100 .. 400", "fig7", ("range2", "F")),
    ("fig7", "|grad Psi| before / after, median [1e6]", "after below before", "fig7", ("hmed", "grad_before", "grad_after")),
    ("fig8", "q''1 realised range [m/s^2]", "axis -750 .. 250", "fig7", ("range", "r", 1)),
    ("fig8", "q''2 realised range [m/s^2]", "axis -100 .. 200", "fig7", ("range", "r", 2)),
    ("fig8", "max of eigenvalues 1,2,3,10,11,12", "axis up to 1.5e11", "fig7", ("eig", (1, 2, 3, 10, 11, 12))),
    ("fig8", "max of eigenvalues 13,14,15,22,23,24", "axis up to 0.8e14", "fig7", ("eig", (13, 14, 15, 22, 23, 24))),
    ("fig9", "rms q - qN [m]", "'good adaptive tracking'", "fig9", ("runs", "rms_error")),
    ("fig9", "|grad Psi| before / after, median [1e6]", "'reduced essentially during 21 steps'", "fig9",
     ("hmed", "grad_before", "grad_after")),
    ("fig10", "lambda range", "axis -5 .. 3", "fig9", ("range2", "lam")),
    ("fig10", "F_opt range [N]", "axis -4 .. 2", "fig9", ("range2", "F_opt")),
    ("fig10", "F applied range [N]", "axis -40 .. 60", "fig9", ("range2", "F")),
)
"""What the paper's figures show, next to what the stored runs give (the paper column is typed from the
paper; the measured column is computed, never typed)."""


def _g(v: float) -> str:
    return _fmt(float(v))


def _measure(kind, steps, horizons, row) -> str:
    nan = float("nan")
    if row is None or steps is None:
        return "missing"
    k = kind[0]
    if k == "runs":
        return " / ".join(_g(_num(row, c)) for c in kind[1:])
    if k == "count":
        return str(len(horizons)) if horizons is not None else "0"
    if k in ("range", "range2", "absmax"):
        cols = [f"{kind[1]}{kind[2]}"] if k == "range" else \
            [c for c in steps.columns if c.startswith(kind[1]) and c[len(kind[1]):].isdigit()]
        cols = [c for c in cols if c in steps.columns]
        if not cols:
            return "not recorded"
        v = steps[cols].to_numpy(float)
        if k == "absmax":
            return _g(np.nanmax(np.abs(v)))
        return f"{_g(np.nanmin(v))} .. {_g(np.nanmax(v))}"
    if horizons is None or not len(horizons):
        return "no horizons"
    if k == "hmax":
        return _g(np.nanmax(horizons[kind[1]].to_numpy(float)) / 1e6)
    if k == "hmed":
        return " / ".join(_g(np.nanmedian(horizons[c].to_numpy(float)) / 1e6) for c in kind[1:])
    if k == "eig":
        M = _eig_matrix(horizons)
        idx = [i - 1 for i in kind[1] if i - 1 < M.shape[1]]
        return _g(np.nanmax(M[:, idx])) if idx else nan
    raise ValueError(kind)


def comparison_table(frames: Frames, selected: dict) -> pd.DataFrame:
    """One row per quantity of :data:`PAPER_REPORTS`: figure, quantity, paper, this run, run id."""
    cache = {}
    rows = []
    for fig, quantity, paper, scen, kind in PAPER_REPORTS:
        row = selected.get(scen)
        if row is not None and scen not in cache:
            cache[scen] = frames.run(str(row["run_id"]))
        steps, hors = cache.get(scen, (None, None))
        rows.append(dict(figure=fig, quantity=quantity, paper=paper, this_run=_measure(kind, steps, hors, row),
                         scenario=scen, run_id="-" if row is None else str(row["run_id"])))
    return pd.DataFrame(rows)

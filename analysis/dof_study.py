"""Worked study: beyond the paper's two oscillators. How does the method do as D and the order n grow?

The paper's title promises "Multiple Degree of Freedom, Higher Order Dynamical Systems" and shows two
second-order oscillators. This script runs ``sweeps/dof_order.yaml`` where the store lacks it (chains of
D = 1, 2, 4, 8, 16 oscillators built from the paper's two, order 2 ``scenario=chain`` and order 3
``scenario=third_order``, the paper's iteration ``transpose`` and the converged ``shooting``, T = 2 s), reads the
store with pandas and writes, per D x order x rule:

- the tracking error: rms of q - qN (against the nominal, every DoF) and of q - q_track (how well the adaptive
  tracker follows the trajectory it is given);
- the |grad Psi| reduction per horizon (median of after / before);
- the J^T J spectrum of the last Jacobian of every horizon (smallest, largest eigenvalue, span in decades;
  J^T J has (N - n) 3 D eigenvalues);
- the real-time factor T / wall.

    python analysis/dof_study.py [--store PATH] [--out DIR] [--no-run]

Outputs in DIR (default ``paper_out/dof``): ``dof_study.png``, ``dof_study.csv``, ``dof_study.md``.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from fpirhc import __version__
from fpirhc import analysis as A
from fpirhc.runs.quoting import quoted
from fpirhc.runs.store import code_fingerprint
from fpirhc.store import Store, resolve_store

DOFS = (1, 2, 4, 8, 16)
ORDERS = {"chain": 2, "third_order": 3}
RULES = ("transpose", "shooting")
T = 2.0


def current(runs):
    """Only the runs this code computed (other code's runs count as missing; the sweep recomputes them)."""
    if runs is None or not len(runs) or "code" not in runs.columns:
        return runs
    return runs[runs["code"] == code_fingerprint()]


def _select(runs, scenario, D, rule):
    return A.select_run(runs, scenario, T, **{"plant.dof": D, "optimizer.rule": rule})


def run_missing(store):
    cmd = [sys.executable, "-m", "fpirhc.sweep", "sweep=dof_order", f"store={quoted(store)}"]
    print("$ " + " ".join(cmd[1:]))
    rc = subprocess.run(cmd).returncode
    if rc == 2:
        raise SystemExit("the sweep rejected its arguments")
    return rc


def _rms(a, b):
    d = np.asarray(a, float) - np.asarray(b, float)
    return float(np.sqrt(np.nanmean(d * d)))


def study(store) -> pd.DataFrame:
    st = Store(store)
    runs = current(st.runs())
    rows = []
    for scenario, n in ORDERS.items():
        for D in DOFS:
            for rule in RULES:
                rec = dict(order=n, D=D, rule=rule, scenario=scenario, n_eig=(6 - n) * 3 * D, status="missing")
                row = _select(runs, scenario, D, rule)
                if row is not None:
                    rec.update(run_id=row["run_id"], status=row["status"], t_end=row.get("t_end"),
                               rms_q_minus_qN=row.get("rms_error"), grad_ratio=row.get("grad_ratio_median"),
                               grad_before=row.get("grad_before_median"), grad_after=row.get("grad_after_median"),
                               eig_min=row.get("eig_min"), eig_max=row.get("eig_max"),
                               eig_span_decades=row.get("eig_span_decades"), wall=row.get("wall_time"),
                               real_time_factor=T / float(row["wall_time"]) if row.get("wall_time") else np.nan,
                               max_abs_F=row.get("max_abs_F"))
                    steps = st.steps(run_ids=[row["run_id"]])
                    if len(steps):
                        q = [f"q{j}" for j in range(1, D + 1)]
                        rec["rms_q_minus_qtrack"] = _rms(steps[q], steps[[f"q_track{j}" for j in range(1, D + 1)]].to_numpy())
                rows.append(rec)
    return pd.DataFrame(rows)


COLUMNS = ["order", "D", "rule", "status", "rms_q_minus_qN", "rms_q_minus_qtrack", "grad_ratio", "grad_after",
           "eig_min", "eig_max", "eig_span_decades", "n_eig", "real_time_factor", "run_id"]


def markdown(table: pd.DataFrame) -> str:
    t = table.reindex(columns=COLUMNS)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for _, r in t.iterrows():
        cells = []
        for c in COLUMNS:
            v = r[c]
            if isinstance(v, (float, np.floating)):
                cells.append("-" if not np.isfinite(v) else f"{v:.3g}")
            else:
                cells.append("-" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(table: pd.DataFrame, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("rms_q_minus_qN", "rms q - qN [m]", True), ("rms_q_minus_qtrack", "rms q - q_track [m]", True),
              ("grad_ratio", "median |grad Psi| after / before", True), ("eig_span_decades", "J^T J span [decades]", False),
              ("eig_max", "largest eigenvalue of J^T J", True), ("real_time_factor", "real-time factor T / wall", True)]
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    style = {("transpose", 2): ("tab:blue", "o-"), ("shooting", 2): ("tab:red", "s-"),
             ("transpose", 3): ("tab:cyan", "o--"), ("shooting", 3): ("tab:orange", "s--")}
    for ax, (col, label, log) in zip(axes.ravel(), panels):
        for (rule, n), (colour, fmt) in style.items():
            g = table[(table["rule"] == rule) & (table["order"] == n) & table["status"].isin(["ok", "diverged"])]
            g = g.sort_values("D")
            if col not in g or not len(g):
                continue
            y = pd.to_numeric(g[col], errors="coerce")
            ok = g["status"] == "ok"
            ax.plot(g["D"], y, fmt, color=colour, label=f"{rule}, order {n}")
            ax.plot(g["D"][~ok], y[~ok], "x", color="k", ms=9)
        ax.set_xscale("log", base=2)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("D (oscillators in the chain)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Chains of D oscillators built from the paper's two, order 2 and 3 (T = 2 s, N = 6, fig9's costs; "
                 "x: diverged)", fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.96))
    fig.text(0.01, 0.005, f"fpirhc {__version__}  |  sweeps/dof_order.yaml", fontsize=6, color="0.35")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", help="result store (default $FPIRHC_STORE or ./results)")
    ap.add_argument("--out", default="paper_out/dof")
    ap.add_argument("--no-run", action="store_true", help="only read the store")
    a = ap.parse_args(argv)
    store = resolve_store(a.store)
    if not a.no_run:
        runs = current(Store(store).runs()) if Path(store).exists() else None
        if any(_select(runs, s, D, r) is None for s in ORDERS for D in DOFS for r in RULES):
            run_missing(store)
    table = study(store)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "dof_study.csv", index=False)
    (out / "dof_study.md").write_text("# Chains of D oscillators and order 3 (sweeps/dof_order.yaml)\n\n" + markdown(table) + "\n")
    plot(table, out / "dof_study.png")
    print(markdown(table))
    print(f"wrote {out}/dof_study.png, .csv, .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())

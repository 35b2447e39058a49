"""An Optuna study of fpirhc runs (``python -m fpirhc.analysis study NAME``) and the derived objectives.

A study (``python -m fpirhc.sweep hydra/sweeper=optuna ...``, :mod:`fpirhc.runs.tune`) is kept in
``<store>/studies/<name>.db``. :func:`study_frames` reads its trials (number, state, values, parameters, run id);
:func:`write_study` prints the best trials (or the Pareto front of a multi-objective study), the optimisation
history and the parameter importances, and draws them in one matplotlib figure.

Parameter importances: the share of the objective's variance among the complete trials with a measured value
(trials that scored ``objective.failed`` left out) that the parameter's groups explain: one-way ANOVA eta^2, a
numeric parameter grouped in quartiles of its values, a categorical one by value. Unlike Optuna's fANOVA it needs
no scikit-learn and no forest: with a handful of trials it is a rough guide, and the report says on how many
trials it rests.

The derived objectives :func:`fidelity_score` and :func:`fidelity_decades` score one runs row against the paper's
figure axes (:mod:`fpirhc.results.fidelity`).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from ..runs.studies import load_study, studies_dir, study_storage
from .fidelity import INSIDE, MISSING, fidelity_table

__all__ = ["fidelity_score", "fidelity_decades", "study_frames", "importances", "best_trials", "write_study", "main"]


def _scored(row: dict) -> pd.DataFrame:
    t = fidelity_table(pd.DataFrame([row]))
    return t[t["verdict"] != MISSING]


def fidelity_score(row: dict) -> float:
    """The fraction of the quantities of the run's scenario whose extent is within half a decade of the paper's
    axis (:func:`fpirhc.results.fidelity.with_fidelity`'s score of one run); nan when none can be scored."""
    t = _scored(row)
    return float(np.mean(t["verdict"] == INSIDE)) if len(t) else math.nan


def fidelity_decades(row: dict) -> float:
    """The mean |log10(run extent / axis extent)| over the scenario's quantities: how many decades the run is
    off the paper's figures on average (0 = every extent on its axis); a continuous companion of the score."""
    t = _scored(row)
    d = np.abs(t["decades"].to_numpy(float)) if len(t) else np.zeros(0)
    d = d[np.isfinite(d)]
    return float(d.mean()) if d.size else math.nan


def study_frames(store, name: str) -> tuple:
    """``(trials, metrics, directions)``: one row per trial (number, state, the values under the metric names,
    ``param:<key>`` columns, run_id, status), the study's metrics and directions. Raises KeyError if none."""
    study = load_study(study_storage(store, name), name)
    if study is None:
        raise KeyError(name)
    dirs = [d.name.lower() for d in study.directions]
    metrics = list(study.user_attrs.get("objective") or [f"value{i}" for i in range(len(dirs))])
    rows = []
    for t in study.get_trials(deepcopy=False):
        r = {"number": t.number, "state": t.state.name}
        vals = t.values or [math.nan] * len(metrics)
        r.update({m: float(v) for m, v in zip(metrics, vals)})
        r.update({f"param:{k}": v for k, v in t.params.items()})
        r.update({k: t.user_attrs.get(k) for k in ("run_id", "status")})
        r["failed_value"] = bool(t.user_attrs.get("failed_value"))  # scored objective.failed (run not ok)
        rows.append(r)
    return pd.DataFrame(rows), metrics, dirs


def best_trials(trials: pd.DataFrame, metrics: list, dirs: list, top: int = 5) -> pd.DataFrame:
    """The best ``top`` complete trials (one metric), or every trial of the Pareto front (several)."""
    ok = trials[(trials["state"] == "COMPLETE")].copy()
    ok = ok[np.isfinite(ok[metrics].to_numpy(float)).all(axis=1)]
    sign = np.array([1.0 if d == "minimize" else -1.0 for d in dirs])
    if len(metrics) == 1:
        return ok.sort_values(metrics[0], ascending=dirs[0] == "minimize").head(top)
    v = ok[metrics].to_numpy(float) * sign
    front = [i for i in range(len(v)) if not any((v[j] <= v[i]).all() and (v[j] < v[i]).any() for j in range(len(v)))]
    return ok.iloc[front].sort_values(metrics[0], ascending=dirs[0] == "minimize")


def importances(trials: pd.DataFrame, metric: str) -> pd.DataFrame:
    """eta^2 of each parameter for ``metric`` (module docstring); columns parameter, importance, n_trials."""
    ok = trials[(trials["state"] == "COMPLETE")]
    if "failed_value" in ok:
        ok = ok[~ok["failed_value"].astype(bool)]  # a penalty is not a measurement
    ok = ok[np.isfinite(ok[metric].to_numpy(float))]
    y = ok[metric].to_numpy(float)
    out = []
    for c in [c for c in trials.columns if c.startswith("param:")]:
        x = ok[c]
        if len(y) < 3 or np.var(y) == 0:
            share = math.nan
        else:
            num = pd.api.types.is_numeric_dtype(x) and x.nunique() > 4
            g = pd.qcut(x.rank(method="first"), 4, labels=False) if num else x.astype(str)
            means = pd.Series(y, index=ok.index).groupby(g.values).transform("mean").to_numpy()
            share = float(((means - y.mean()) ** 2).sum() / ((y - y.mean()) ** 2).sum())
        out.append({"parameter": c[len("param:"):], "importance": share, "n_trials": len(y)})
    return pd.DataFrame(out, columns=["parameter", "importance", "n_trials"]).sort_values("importance", ascending=False)


def _plot(trials: pd.DataFrame, metrics: list, dirs: list, imp: pd.DataFrame, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ok = trials[trials["state"] == "COMPLETE"]
    m = metrics[0]
    y = ok[m].to_numpy(float)
    fin = np.isfinite(y)
    if len(metrics) == 1:
        ax[0].plot(ok["number"][fin], y[fin], "o", label="trial")
        best = np.minimum.accumulate(np.where(fin, y, np.inf)) if dirs[0] == "minimize" else \
            np.maximum.accumulate(np.where(fin, y, -np.inf))
        ax[0].step(ok["number"], best, where="post", label="best so far")
        ax[0].set_xlabel("trial")
        ax[0].set_ylabel(f"{m} ({dirs[0]})")
        ax[0].set_title("optimisation history")
    else:
        front = best_trials(trials, metrics, dirs)
        ok = ok[np.isfinite(ok[metrics[:2]].to_numpy(float)).all(axis=1)]
        bad = ok["failed_value"].astype(bool) if "failed_value" in ok else np.zeros(len(ok), bool)
        ax[0].plot(ok[metrics[0]][~bad], ok[metrics[1]][~bad], "o", alpha=0.5, label="trial")
        if bad.any():
            ax[0].plot(ok[metrics[0]][bad], ok[metrics[1]][bad], "x", color="grey", label="run not ok (failed value)")
        ax[0].plot(front[metrics[0]], front[metrics[1]], "s", color="C3", label="Pareto front")
        ax[0].set_xlabel(f"{metrics[0]} ({dirs[0]})")
        ax[0].set_ylabel(f"{metrics[1]} ({dirs[1]})")
        ax[0].set_title("trials and Pareto front")
    ax[0].legend()
    ax[1].barh(imp["parameter"], imp["importance"].fillna(0.0))
    ax[1].set_xlabel(f"importance for {m} (eta^2, {int(imp['n_trials'].max()) if len(imp) else 0} trials)")
    ax[1].set_title("parameter importances")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_study(store, name: str, out=None, echo=print, top: int = 5) -> dict:
    """Print the study's best trials, history and importances; write ``<out>/<name>.png`` and ``.csv``."""
    trials, metrics, dirs = study_frames(store, name)
    out = Path(out) if out is not None else studies_dir(store)
    n_complete = int((trials["state"] == "COMPLETE").sum()) if len(trials) else 0
    echo(f"study {name}: {len(trials)} trials ({n_complete} complete); objective "
         + ", ".join(f"{m} ({d})" for m, d in zip(metrics, dirs)))
    if not n_complete:
        return {"trials": trials}
    best = best_trials(trials, metrics, dirs, top)
    params = [c for c in trials.columns if c.startswith("param:")]
    cols = ["number", *metrics, *params, "status", "run_id"]
    shown = best.assign(trials=best.groupby("run_id")["number"].transform("size")).drop_duplicates("run_id")
    what = f"{len(best)} trials, {len(shown)} distinct runs"
    echo((f"best trials ({what}):" if len(metrics) == 1 else f"Pareto front ({what}):"))
    echo(shown[cols + ["trials"]].to_string(index=False))
    echo("history:")
    echo(trials[["number", "state", *metrics, *params, "status"]].to_string(index=False))
    imp = importances(trials, metrics[0])
    echo(f"parameter importances for {metrics[0]} (eta^2 over the {int(imp['n_trials'].max()) if len(imp) else 0} "
         f"complete trials with a measured value):")
    echo(imp.to_string(index=False))
    fig = out / f"{name}.png"
    _plot(trials, metrics, dirs, imp, fig)
    trials.to_csv(out / f"{name}.csv", index=False)
    echo(f"figure {fig}; trials {out / f'{name}.csv'}")
    return {"trials": trials, "best": best, "importances": imp, "figure": fig}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m fpirhc.analysis study NAME [--store PATH] [--out DIR] [--top K]``: 0, 1 (no such study)."""
    from ..runs.store import resolve_store

    p = argparse.ArgumentParser(prog="python -m fpirhc.analysis study",
                                description="An Optuna study of the store: best trials, history, importances.")
    p.add_argument("name", help="the study's name (<store>/studies/<name>.db)")
    p.add_argument("--store", default=None, help="store path (default $FPIRHC_STORE or ./results)")
    p.add_argument("--out", default=None, help="folder of the figure and the trials CSV (default <store>/studies)")
    p.add_argument("--top", type=int, default=5, help="best trials shown (one objective)")
    a = p.parse_args(argv)
    store = resolve_store(a.store)
    try:
        write_study(store, a.name, a.out, top=a.top)
    except KeyError:
        have = sorted(q.stem for q in studies_dir(store).glob("*.db"))
        print(f"python -m fpirhc.analysis study: no study {a.name!r} in {studies_dir(store)}"
              + (f"; studies: {', '.join(have)}" if have else ""), file=sys.stderr)
        return 1
    return 0

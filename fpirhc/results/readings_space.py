"""The readings as a space (issue 23): which key decides what, the trade-off, and what no reading reproduces.

From a readings table (:func:`fpirhc.results.readings.readings_table`, one row per reading):

- :func:`main_effects`: per key and value, the mean (and best) fidelity and the mean number of claims supported
  over every reading with that value (the product is balanced, so each mean is over the same mix of the
  other keys);
- :func:`interactions`: for each pair of keys the two-way table of mean fidelity and the part of it the main
  effects do not explain (the rms of the residual of the additive fit over the pair's cells), ranked;
- :func:`pareto_front`: the readings no other reading beats on both fidelity and claims supported;
- :func:`reproduces`: the readings that reproduce the figures' magnitudes and the claims together (every
  quantity inside, every measured claim supported), and the best any reading reaches on each.

The claims counted across the space are the ``base`` ones, those a reading's own runs measure (the same for
every reading); the readings with the extra runs of :mod:`fpirhc.results.readings_extra` also have a verdict
on every claim (``claims_*``).
"""
from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

__all__ = ["main_effects", "interactions", "pareto_front", "reproduces", "plot_effects", "plot_pareto",
           "SPACE_FIDELITY", "SPACE_CLAIMS"]

SPACE_FIDELITY = "fidelity"
SPACE_CLAIMS = "base_supported"


def _keys(table: pd.DataFrame, keys) -> list[str]:
    return [k for k in keys if k in table.columns and table[k].nunique() > 1]


def main_effects(table: pd.DataFrame, keys) -> pd.DataFrame:
    """One row per (key, value): n readings, mean / max fidelity, mean / max claims supported, and the key's
    range of mean fidelity (the spread its values make, the same on every row of the key)."""
    rows = []
    for k in _keys(table, keys):
        g = table.groupby(k, sort=True)
        eff = g[SPACE_FIDELITY].mean()
        for v, sub in g:
            rows.append({"key": k, "value": v, "n": len(sub), "mean_fidelity": float(sub[SPACE_FIDELITY].mean()),
                         "max_fidelity": float(sub[SPACE_FIDELITY].max()),
                         "mean_claims": float(sub[SPACE_CLAIMS].mean()), "max_claims": int(sub[SPACE_CLAIMS].max()),
                         "key_spread": float(eff.max() - eff.min())})
    out = pd.DataFrame(rows)
    if not len(out):
        return out
    return out.sort_values(["key_spread", "key", "mean_fidelity"], ascending=[False, True, False],
                           kind="stable").reset_index(drop=True)


def interactions(table: pd.DataFrame, keys, metric: str = SPACE_FIDELITY) -> pd.DataFrame:
    """One row per pair of keys: ``interaction`` = rms over the pair's cells of (cell mean - row effect -
    column effect + grand mean) of ``metric``, with the spread of the cell means; ranked, largest first."""
    rows = []
    for a, b in itertools.combinations(_keys(table, keys), 2):
        cell = table.groupby([a, b])[metric].mean().unstack()
        grand = float(np.nanmean(cell.to_numpy()))
        resid = cell.sub(cell.mean(axis=1), axis=0).sub(cell.mean(axis=0), axis=1) + grand
        rows.append({"key_a": a, "key_b": b, "interaction": float(np.sqrt(np.nanmean(resid.to_numpy() ** 2))),
                     "cell_spread": float(np.nanmax(cell.to_numpy()) - np.nanmin(cell.to_numpy()))})
    out = pd.DataFrame(rows)
    return out.sort_values("interaction", ascending=False, kind="stable").reset_index(drop=True) if len(out) else out


def two_way(table: pd.DataFrame, a: str, b: str, metric: str = SPACE_FIDELITY) -> pd.DataFrame:
    """The mean of ``metric`` per (value of a, value of b)."""
    return table.groupby([a, b])[metric].mean().unstack()


def pareto_front(table: pd.DataFrame, x: str = SPACE_FIDELITY, y: str = SPACE_CLAIMS) -> pd.DataFrame:
    """The readings not dominated on (x, y), both larger-is-better: for each distinct y the best x, kept where
    it beats every reading with more claims. Sorted by y descending."""
    t = table[np.isfinite(table[x].astype(float))]
    if not len(t):
        return t
    best = t.sort_values([y, x], ascending=[False, False], kind="stable")
    keep, top_x = [], -np.inf
    for _, g in best.groupby(y, sort=False):
        gx = g[x].max()
        if gx > top_x:
            keep.append(g[g[x] == gx])
            top_x = gx
    return pd.concat(keep).sort_values([y, x], ascending=[False, False], kind="stable")


def reproduces(table: pd.DataFrame) -> dict:
    """What the space reaches: the best fidelity, how many readings have every quantity inside, the most base
    claims supported (and of how many measured), and the readings that have both (fidelity 1 and every
    measured base claim supported)."""
    t = table[np.isfinite(table[SPACE_FIDELITY].astype(float))]
    if not len(t):
        return {"n": 0}
    both = t[(t[SPACE_FIDELITY] >= 1.0) & (t[SPACE_CLAIMS] >= t["base_measured"])]
    return {"n": int(len(table)), "best_fidelity": float(t[SPACE_FIDELITY].max()),
            "n_all_inside": int((t[SPACE_FIDELITY] >= 1.0).sum()), "most_claims": int(t[SPACE_CLAIMS].max()),
            "claims_measured": int(t["base_measured"].max()),
            "n_all_claims": int((t[SPACE_CLAIMS] >= t["base_measured"]).sum()),
            "both": list(both["reading"])}


def plot_effects(effects: pd.DataFrame, path) -> None:
    """Per key, its values' mean fidelity (bars) and mean claims supported (dots, right axis)."""
    from .figures import _plt

    plt = _plt()
    keys = list(dict.fromkeys(effects["key"]))
    fig, axes = plt.subplots(1, max(1, len(keys)), figsize=(2.2 * max(1, len(keys)), 3.2), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, k in zip(axes, keys):
        e = effects[effects["key"] == k]
        xs = np.arange(len(e))
        ax.bar(xs, e["mean_fidelity"], color="tab:green", alpha=0.7)
        ax.set_xticks(xs, e["value"], rotation=60, ha="right", fontsize=7)
        ax.set_title(k, fontsize=8)
        ax.set_ylim(0, 1)
        ax2 = ax.twinx()
        ax2.plot(xs, e["mean_claims"], "o", color="tab:purple")
        ax2.set_ylim(0, max(1.0, float(effects["max_claims"].max())))
        ax2.tick_params(labelsize=7)
    axes[0].set_ylabel("mean fidelity (bars)")
    fig.suptitle("main effects over the readings: mean fidelity (green) and mean claims supported (purple, right)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pareto(table: pd.DataFrame, front: pd.DataFrame, path) -> None:
    """Every reading as (fidelity, claims supported), jittered, the front marked."""
    from .figures import _plt

    plt = _plt()
    rng = np.random.default_rng(0)
    fig, ax = plt.subplots(figsize=(6, 4))
    y = table[SPACE_CLAIMS].to_numpy(float)
    ax.scatter(table[SPACE_FIDELITY], y + rng.uniform(-0.2, 0.2, len(y)), s=4, alpha=0.3, color="0.4",
               label=f"{len(table)} readings")
    ax.plot(front[SPACE_FIDELITY], front[SPACE_CLAIMS], "o-", color="tab:red", label="Pareto front")
    ax.set_xlabel("fidelity to the paper's figure axes")
    ax.set_ylabel("claims supported (of those a reading's own runs measure)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""Plotting helpers, one per paper figure (2-10), and :func:`plot_figure`, which draws one from frames.

Every figure carries a footer with the fpirhc version and the run ids it was drawn from.
"""
from __future__ import annotations

import sys
from typing import Mapping, Optional

import numpy as np
import pandas as pd

from .. import __version__
from .load import Frames

__all__ = ["FIGURES", "plot_figure", "plot_fig2", "plot_fig3", "plot_fig4", "plot_fig5", "plot_fig6", "plot_fig7",
           "plot_fig8", "plot_fig9", "plot_fig10", "PAPER_EIGENVALUES"]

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

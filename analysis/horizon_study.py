"""Worked study: does a longer horizon reduce the tracking delay? (the paper's open question, Conclusions)

The paper attributes the deviation of Fig. 4 to an "accumulated delay" caused by the finite-difference
constraints and guesses that a longer horizon (more than N = 6 grid points) would reduce it. This script
reads the store with pandas, runs what is missing through the sweep CLI, and answers with numbers:

    python analysis/horizon_study.py [--store PATH] [--out DIR] [--T SECONDS] [--scenarios fig4,fig9]
                                     [--horizons 6,10,20] [--no-run]

It writes to DIR (default ``paper_out/horizon_study``): ``horizon_study.png`` (RMS error and delay against
the horizon length; the error q1 - qN1 over time per horizon), ``horizon_study.csv`` and
``horizon_study.md`` (one row per scenario x horizon).

The second part gives the horizon leverage (``sweeps/horizon_leverage.yaml``, 256 runs of 3 s, skipped with
``--no-leverage``): the horizon's time span (N - 1) horizon_dt from 5 ms to 975 ms, the paper's iteration and
the converged optimum, adaptive tracking and classical RHC, from the nominal's start and 0.5 m off it.
``horizon_leverage.png`` plots rms error and delay against the span, one line per rule and scenario;
``horizon_leverage.csv`` / ``.md`` hold the numbers.

The delay is measured two ways: over the whole run (``delay_q*`` of the runs table, cross-correlation of q
against qN) and per 1 s window (the same estimator on each window of the stored steps), which shows whether
a delay *accumulates*. ``rms_q_minus_qtrack`` separates how well the plant follows the trajectory it was
given from how far that trajectory is from the nominal (``rms_qtrack_minus_qN``).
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
from fpirhc.method.result import tracking_delay
from fpirhc.results.delays import delay_reduced, lags, mean_delay
from fpirhc.results.leverage import leverage_table
from fpirhc.runs.quoting import quoted
from fpirhc.runs.store import code_fingerprint
from fpirhc.store import Store, resolve_store

WINDOW_S = 1.0
"""Length [s] of the windows the accumulated delay is measured on (a 6 s run gives six)."""


def current(runs):
    """The runs computed by this code: a run stored by other code (the store's ``code`` column differs from
    :func:`fpirhc.store.code_fingerprint`) counts as missing, so the sweep computes it again (it does the same
    for stale runs) instead of the study reading numbers the code would no longer give."""
    if runs is None or not len(runs) or "code" not in runs.columns:
        return runs
    return runs[runs["code"] == code_fingerprint()]


def missing_runs(runs, scenarios, horizons, T):
    return [(s, n) for s in scenarios for n in horizons if A.select_run(runs, s, T, horizon=n) is None]


def run_missing(store, scenarios, horizons, T):
    cmd = [sys.executable, "-m", "fpirhc.sweep", f"scenario={','.join(scenarios)}",
           f"+horizon={','.join(map(str, horizons))}", f"store={quoted(store)}"]
    if T is not None:
        cmd.append(f"T={T:g}")
    print("$ " + " ".join(cmd[1:]))
    rc = subprocess.run(cmd).returncode
    if rc == 2:
        raise SystemExit("the sweep rejected its arguments")
    return rc


def window_delays(steps: pd.DataFrame, dt: float, window: float = WINDOW_S) -> list[float]:
    """Mean over the DoFs of the signed delay of q behind qN (negative: q leads) in consecutive windows of
    ``window`` seconds."""
    dofs = sorted({int(c[1:]) for c in steps.columns if c[:1] == "q" and c[1:].isdigit()})
    t = steps["t"].to_numpy(float)
    out = []
    start = t[0] if len(t) else 0.0
    while len(t) and start + window <= t[-1] + 1.5 * dt:  # a 6 s run (t = 0 .. 5.999) has six windows
        m = (t >= start - dt / 2) & (t < start + window - dt / 2)
        d = [tracking_delay(steps.loc[m, f"qN{j}"].to_numpy(), steps.loc[m, f"q{j}"].to_numpy(), dt,
                            max_lag=window / 2) for j in dofs]
        out.append(float(np.nanmean(d)) if np.any(np.isfinite(d)) else float("nan"))
        start += window
    return out


def _rms(a, b):
    d = np.asarray(a, float) - np.asarray(b, float)
    return float(np.sqrt(np.nanmean(d * d)))


def study(store, scenarios, horizons, T):
    st = Store(store)
    runs = st.runs()
    rows, series = [], {}
    for s in scenarios:
        for n in horizons:
            row = A.select_run(runs, s, T, horizon=n)
            rec = {"scenario": s, "horizon": n, "run_id": None, "status": "missing"}
            if row is not None:
                rec.update({k: row.get(k) for k in ("run_id", "status", "T", "t_end", "rms_error", "rms_error_q1",
                                                    "rms_error_q2", "delay_q1", "delay_q2", "max_error_q1",
                                                    "max_error_q2", "max_abs_F")})
                rec["mean_delay"] = mean_delay(row)
                rec["lagging"] = lags(row, A.DELAY_MIN_S)
                steps = st.steps(run_ids=[row["run_id"]])
                if len(steps):
                    dt = float(row["dt"])
                    wd = window_delays(steps, dt)
                    rec["window_delays"] = " ".join(f"{d:.3f}" for d in wd)
                    rec["last_window_delay"] = wd[-1] if wd else float("nan")
                    rec["rms_q_minus_qtrack"] = _rms(steps[["q1", "q2"]], steps[["q_track1", "q_track2"]].to_numpy())
                    rec["rms_qtrack_minus_qN"] = _rms(steps[["q_track1", "q_track2"]], steps[["qN1", "qN2"]].to_numpy())
                    series[(s, n)] = (steps["t"].to_numpy(), steps["q1"].to_numpy() - steps["qN1"].to_numpy(),
                                      str(row["run_id"]))
            rows.append(rec)
    return pd.DataFrame(rows), series


def verdict_lines(table: pd.DataFrame) -> list[str]:
    out = []
    for s, g in table.groupby("scenario", sort=False):
        g = g[g["status"].isin(["ok", "diverged"])].sort_values("horizon")
        if len(g) < 2:
            out.append(f"- {s}: not enough runs")
            continue
        first, last = g.iloc[0], g.iloc[-1]
        d0, d1 = first["mean_delay"], last["mean_delay"]
        e0, e1 = first["rms_error"], last["rms_error"]
        dtxt = ("no delay at N = %d (signed mean %.3g s; a delay needs every DoF lagging, mean > %g s)"
                % (first["horizon"], d0, A.DELAY_MIN_S) if not first.get("lagging") else
                "delay %.3g s -> %.3g s (%s)" % (d0, d1, "reduced" if delay_reduced(d0, d1, A.HORIZON_DELAY_REL)
                                                 else "not reduced"))
        etxt = "rms error %.4g m -> %.4g m (%s)" % (e0, e1, "reduced" if e1 < A.HORIZON_RMS_REL * e0 else "not reduced")
        out.append(f"- {s}, N = {int(first['horizon'])} -> {int(last['horizon'])}: {dtxt}; {etxt}; "
                   f"q - q_track {first.get('rms_q_minus_qtrack', float('nan')):.3g} -> "
                   f"{last.get('rms_q_minus_qtrack', float('nan')):.3g} m, q_track - qN "
                   f"{first.get('rms_qtrack_minus_qN', float('nan')):.3g} -> {last.get('rms_qtrack_minus_qN', float('nan')):.3g} m")
    return out


def plot(table, series, scenarios, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(scenarios), figsize=(6 * len(scenarios), 7), squeeze=False)
    for c, s in enumerate(scenarios):
        g = table[(table["scenario"] == s) & table["status"].isin(["ok", "diverged"])].sort_values("horizon")
        ax = axes[0, c]
        ax.plot(g["horizon"], g["rms_error"], "o-", label="rms error q - qN [m]")
        ax.set_xlabel("Horizon length N [grid points]")
        ax.set_ylabel("[m]")
        ax2 = ax.twinx()
        ax2.plot(g["horizon"], g["mean_delay"], "s--", color="tab:red", label="signed mean delay [s]")
        ax2.set_ylabel("delay [s]")
        ax.set_title(f"{s}: error and delay against the nominal", fontsize=9)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7)
        ax.grid(alpha=0.3)
        ax = axes[1, c]
        for (ss, n), (t, e, _) in sorted(series.items()):
            if ss == s:
                ax.plot(t, e, lw=0.6, label=f"N = {n}")
        ax.set_xlabel("Time [s]")
        ax.set_ylabel("q1 - qN1 [m]")
        ax.set_title(f"{s}: error of q1 over time", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    ids = [r for r in table["run_id"] if isinstance(r, str)]
    fig.text(0.01, 0.005, f"fpirhc {__version__}  |  run ids: {', '.join(ids)}", fontsize=6, color="0.35")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_leverage(store):
    cmd = [sys.executable, "-m", "fpirhc.sweep", "sweep=horizon_leverage", f"store={quoted(store)}"]
    print("$ " + " ".join(cmd[1:]))
    if subprocess.run(cmd).returncode == 2:
        raise SystemExit("the sweep rejected its arguments")


def plot_leverage(table: pd.DataFrame, path):
    """rms error and delay against the horizon's span: a column per (start, controller), a line per rule and
    scenario (markers: the grid spacing)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(st, m) for st in table["start"].unique() for m in table["mode"].unique()]
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 7), squeeze=False, sharex=True)
    colours = {("transpose", "fig9"): "tab:blue", ("shooting", "fig9"): "tab:red",
               ("transpose", "fig5"): "tab:cyan", ("shooting", "fig5"): "tab:orange"}
    markers = {0.001: "o", 0.005: "s", 0.01: "^", 0.025: "D"}
    for c, (start, mode) in enumerate(panels):
        g = table[(table["start"] == start) & (table["mode"] == mode)]
        for (rule, scen), gg in g.groupby(["rule", "scenario"], sort=False):
            gg = gg.sort_values("span")
            ok = gg["status"] == "ok"
            for r, key in enumerate(("rms_error", "delay")):
                ax = axes[r, c]
                ax.plot(gg["span"], gg[key].where(ok), "-", color=colours.get((rule, scen), "k"), lw=1,
                        label=f"{scen} {rule}")
                for hdt, m in markers.items():
                    sel = ok & np.isclose(gg["horizon_dt"], hdt)
                    ax.plot(gg.loc[sel, "span"], gg.loc[sel, key], m, color=colours.get((rule, scen), "k"), ms=4)
                bad = ~ok & (gg["status"] != "missing")
                if bad.any():
                    ax.plot(gg.loc[bad, "span"], np.zeros(int(bad.sum())), "x", color="k", ms=6)
        for r, (key, unit) in enumerate((("rms_error", "rms error q - qN [m]"), ("delay", "signed mean delay [s]"))):
            ax = axes[r, c]
            ax.set_xscale("log")
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3, which="both")
            if r == 0:
                ax.set_title(f"{'adaptive tracking' if mode == 'track' else 'classical RHC (F_opt applied)'}, "
                             f"start {start}", fontsize=9)
            else:
                ax.set_xlabel("horizon span (N - 1) horizon_dt [s]")
    axes[0, 0].legend(fontsize=7, title="o 1 ms  s 5 ms  ^ 10 ms  D 25 ms; x diverged", title_fontsize=6)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.text(0.01, 0.005, f"fpirhc {__version__}  |  {table['run_id'].notna().sum()} runs of "
             "sweeps/horizon_leverage.yaml (ids in horizon_leverage.csv)", fontsize=6, color="0.35")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def leverage_markdown(table: pd.DataFrame) -> str:
    """Pivot tables: rms error and delay per (start, controller, rule) against the span, per scenario."""
    out = []
    for scen, g in table.groupby("scenario", sort=False):
        for key, title in (("rms_error", "rms error against the nominal [m]"), ("delay", "signed mean delay [s]")):
            val = g.assign(v=np.where(g["status"] == "ok", g[key].map(lambda v: f"{v:.3g}"),
                                      g["status"].str.replace("missing", "-")))
            pv = val.pivot_table(index=["start", "mode", "rule"], columns="span", values="v", aggfunc="first",
                                 sort=False)
            pv = pv.reindex(sorted(pv.columns), axis=1)
            pv.columns = [f"{1e3 * s:g} ms" for s in pv.columns]
            out += [f"### {scen}: {title} against the horizon span\n", A.format_markdown(pv.reset_index()), ""]
    return "\n".join(out)


def _shown(path: Path) -> str:
    """The store path relative to the working directory when inside it (so the table does not name the machine)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--store", default=None)
    p.add_argument("--out", default="paper_out/horizon_study")
    p.add_argument("--T", type=float, default=None, help="simulated time (default: the presets' 6 s)")
    p.add_argument("--scenarios", default="fig4,fig9")
    p.add_argument("--horizons", default="6,10,20")
    p.add_argument("--no-run", action="store_true", help="only read the store")
    p.add_argument("--no-leverage", action="store_true", help="skip the horizon-leverage study")
    a = p.parse_args(argv)
    store = resolve_store(a.store)
    scenarios = [s for s in a.scenarios.split(",") if s]
    horizons = [int(n) for n in a.horizons.split(",") if n]
    Tsel = "preset" if a.T is None else a.T
    runs = Store(store).runs()
    missing = missing_runs(current(runs), scenarios, horizons, Tsel)
    if missing and not a.no_run:
        print(f"missing or computed by other code: {len(missing)} runs: {missing}; running them")
        run_missing(store, scenarios, horizons, a.T)
    elif missing:
        absent = missing_runs(runs, scenarios, horizons, Tsel)
        stale = [m for m in missing if m not in absent]
        if stale:
            print(f"warning: --no-run reads {len(stale)} runs computed by other code: {stale}", file=sys.stderr)
    table, series = study(store, scenarios, horizons, Tsel)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = [c for c in ("scenario", "horizon", "run_id", "status", "T", "rms_error", "rms_error_q1", "rms_error_q2",
                        "delay_q1", "delay_q2", "mean_delay", "lagging", "window_delays", "last_window_delay",
                        "rms_q_minus_qtrack", "rms_qtrack_minus_qN", "max_abs_F") if c in table.columns]
    table = table[cols]
    table.to_csv(out / "horizon_study.csv", index=False, lineterminator="\n")
    plot(table, series, scenarios, out / "horizon_study.png")
    lines = verdict_lines(table)
    (out / "horizon_study.md").write_text("\n".join([
        "# Does a longer horizon reduce the tracking delay?\n",
        f"Store `{_shown(store)}`; delays by cross-correlation of q against qN (whole run, and per {WINDOW_S:g} s window: "
        "`window_delays`, mean over DoFs of the signed delay in s, negative = q leads). Thresholds: `fpirhc.analysis.DELAY_MIN_S`, "
        "`HORIZON_DELAY_REL`, `HORIZON_RMS_REL`. A window delay equal to half the window "
        f"({WINDOW_S / 2:g} s) is the limit of the lag search: the motions have drifted out of phase.\n",
        A.format_markdown(table), "\n## Answer\n", *lines, ""]))
    print("\n".join(lines))
    print(f"wrote {out}/horizon_study.png, .csv, .md")
    if not a.no_leverage:
        runs = Store(store).runs()
        fresh = leverage_table(current(runs))
        if (fresh["status"] == "missing").any() and not a.no_run:
            print(f"missing or computed by other code: {(fresh['status'] == 'missing').sum()} leverage runs; "
                  "running sweep=horizon_leverage")
            run_leverage(store)
            runs = Store(store).runs()
        lev = leverage_table(runs)
        lev.to_csv(out / "horizon_leverage.csv", index=False, lineterminator="\n")
        plot_leverage(lev, out / "horizon_leverage.png")
        claims = A.evaluate_claims(runs)
        mine = claims[claims["claim"].str.contains("horizon span|beats applying|reduces the delay, with")]
        (out / "horizon_leverage.md").write_text("\n".join([
            "# Does the horizon have leverage?\n",
            f"Store `{_shown(store)}`, `sweeps/horizon_leverage.yaml` (T = 3 s). The horizon spans (N - 1) horizon_dt; "
            "`track` is the paper's adaptive tracking of qRealEst, `direct` classical RHC (the optimal forces, held "
            "for horizon_dt, applied to the plant). Cells: the value, or the run's status when it did not end ok.\n",
            leverage_markdown(lev), "## Claims\n", A.claims_markdown(mine, title="The leverage claims"), ""]))
        print(f"wrote {out}/horizon_leverage.png, .csv, .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate the paper's figures and tables from the store: ``python -m fpirhc.paper``.

::

    python -m fpirhc.paper [--store PATH] [--out DIR] [--T SECONDS] [--no-run] [--reproduction FILE]

The runs go to ``--store`` if given, else to a store of the paper's own inside the output folder
(``DIR/store``, :data:`STORE_SUBDIR`): the paper's runs are never mixed into the user's ``./results`` or
``$FPIRHC_STORE`` unless that store is named with ``--store``.

1. runs, through the sweep CLI in a subprocess (cached runs are reused), the ``paper`` sweep and the extra
   runs the claims need (:data:`SWEEPS`: fig9 with PID from the start, fig4 and fig9 at horizons 10 and 20);
2. reads the store and writes to DIR (default ``paper_out/``):

   - ``fig2.png`` .. ``fig10.png``: the paper's figures (helpers in :mod:`fpirhc.analysis`);
   - ``table1.md``: the exact and approximate parameters the runs actually used (built from their configs);
   - ``results.md`` / ``results.csv``: one row per scenario with the summary metrics, plus numbers read from
     the stored steps (forces, multipliers, tracking error against the tracked trajectory);
   - ``claims.md``: the paper's claims with numbers and verdicts (:func:`fpirhc.analysis.evaluate_claims`);
   - ``comparison.md``: figure by figure, what the paper shows next to the same quantity in this run.

The tables contain no wall times or timestamps, so two runs on the same store give identical tables.
``--reproduction FILE`` also rewrites the generated part of ``REPRODUCTION.md`` (between the markers
``<!-- BEGIN GENERATED -->`` and ``<!-- END GENERATED -->``).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path
from typing import Optional, Sequence

from .. import __version__
from .claims import claims_markdown, evaluate_claims
from .figures import FIGURES, _footer, _plt, plot_figure
from .load import Frames, load, select_run, trusted
from .paper_tables import (PAPER_REPORTS, RESULT_COLUMNS, RULE_RUNS, RULES, SHOOTING_ITERATIONS, STEP_COLUMNS,
                           _extra_rows, _rule_rows, comparison_table, results_markdown, results_table,
                           rule_overrides, step_numbers, table1_markdown)
from .readings_report import READING_SWEEPS
from .summary import format_markdown

__all__ = ["SWEEPS", "PAPER_SCENARIOS", "run_sweeps", "write_outputs", "table1_markdown", "results_table",
           "step_numbers", "comparison_table", "PAPER_REPORTS", "update_reproduction", "main", "RULES", "RULE_RUNS",
           "SHOOTING_ITERATIONS", "rule_overrides", "RESULT_COLUMNS", "STEP_COLUMNS", "BEGIN", "END", "STORE_SUBDIR",
           "default_store", "write_readings", "READING_SWEEPS"]

PAPER_SCENARIOS = ("free_decoupled", "free_coupled", "fig4", "fig4_untamed", "fig5_nonadaptive", "fig5",
                   "fig7", "fig9")
"""The scenarios of the ``paper`` sweep, in the paper's order."""

SWEEPS = (
    ("sweep=paper",),
    ("scenario=fig9", "tracking.t_switch=0"),
    ("scenario=fig4,fig9", "+horizon=10,20"),
    ("scenario=fig5,fig9", "optimizer.rule=" + ",".join(r for r in RULES[1:] if r != "shooting")),
    ("scenario=fig5,fig9", "optimizer.rule=shooting", f"optimizer.iterations={SHOOTING_ITERATIONS}"),
)
"""Sweep CLI argument sets: the paper sweep, the extra runs the claims need (analysis.EXTRA_RUNS), and the
other step rules on fig5 / fig9 (:data:`RULE_RUNS`: are the tiny optimised forces the FPI rules'? shooting
and ipopt solve each horizon to convergence)."""

BEGIN, END = "<!-- BEGIN GENERATED -->", "<!-- END GENERATED -->"

STORE_SUBDIR = "store"
"""The store's folder inside ``--out`` when no ``--store`` is given."""


def default_store(out) -> Path:
    """The paper's own store: ``<out>/store`` (absolute)."""
    return Path(out).expanduser().absolute() / STORE_SUBDIR


# ---------------------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------------------

def run_sweeps(store: Path, T: Optional[float] = None, extra: Sequence[str] = (), echo=print,
               sweeps=None) -> list[int]:
    """Run ``sweeps`` (default :data:`SWEEPS`) through ``python -m fpirhc.sweep`` into ``store``; return the exit codes.

    Exit code 2 (bad input) raises ``RuntimeError``; 1 (some job failed) is reported and the failed runs
    appear as 'not measurable' in the claims.
    """
    codes = []
    for args in (SWEEPS if sweeps is None else sweeps):
        from ..runs.quoting import quoted

        cmd = [sys.executable, "-m", "fpirhc.sweep", *args, f"store={quoted(store)}"]
        if T is not None:
            cmd.append(f"T={T:g}")
        cmd.extend(extra)
        echo("$ " + " ".join(cmd[1:]))
        proc = subprocess.run(cmd, env={**os.environ, "MPLBACKEND": "Agg"})
        codes.append(proc.returncode)
        if proc.returncode == 2:
            raise RuntimeError(f"sweep rejected its arguments ({' '.join(args)}); nothing was run")
        if proc.returncode != 0:
            echo(f"warning: {' '.join(args)} exited {proc.returncode} (some job failed; see the store's runs table)")
    return codes


# ---------------------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------------------

def _placeholder(name: str, missing: list[str]):
    plt = _plt()
    fig = plt.figure(figsize=(8, 3))
    fig.text(0.5, 0.5, f"{name}: no usable stored run for {', '.join(missing)}", ha="center", va="center")
    _footer(fig)
    return fig


def write_outputs(store=None, out="paper_out", T=None, echo=print) -> dict:
    """Read ``store`` (a path, or :class:`fpirhc.analysis.Frames`) and write the figures and tables to ``out``.

    ``store`` None reads the paper's own store, :func:`default_store` (``<out>/store``). Returns ``{name: path}``.
    ``T`` None selects each preset's own simulated time (6 s control runs, 8 s free runs).
    """
    out = Path(out)
    if store is None:
        store = default_store(out)
    out.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    Tsel = "preset" if T is None else float(T)
    if isinstance(store, Frames):  # already loaded (e.g. from Result objects)
        frames = store
        runs = frames.runs
        selected = {s: select_run(runs, s, Tsel) for s in PAPER_SCENARIOS}
    else:
        runs, damaged = trusted(load(store, steps=False, horizons=False).runs, store)
        if damaged:
            shown = "; ".join(f"{r}: {w}" for r, w in sorted(damaged.items())[:5])
            echo(f"left out {len(damaged)} damaged run(s), not the ones written ({shown}"
                 f"{'; ...' if len(damaged) > 5 else ''}); python -m fpirhc.store verify --repair recomputes them")
        selected = {s: select_run(runs, s, Tsel) for s in PAPER_SCENARIOS}
        ids = {str(r["run_id"]) for r in selected.values() if r is not None}
        for s, rule in RULE_RUNS:
            r = select_run(runs, s, Tsel, **rule_overrides(rule))
            if r is not None:
                ids.add(str(r["run_id"]))
        ids = sorted(ids)
        frames = load(store, run_id=ids) if ids else Frames(runs)
        frames.runs = runs
    written = {}
    for name, (fn, scen, single) in FIGURES.items():
        missing = [s for s in scen if selected.get(s) is None or str(selected[s].get("status")) == "failed"]
        if missing:
            fig = _placeholder(name, missing)
        else:
            fig = plot_figure(name, frames, {s: str(selected[s]["run_id"]) for s in scen})
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written[name] = path
    (out / "table1.md").write_text(table1_markdown(runs, selected))
    results = results_table(frames, selected)
    results.to_csv(out / "results.csv", index=False, lineterminator="\n")
    extra = _extra_rows(runs, Tsel)
    (out / "results.md").write_text(results_markdown(results, extra, _rule_rows(frames, runs, Tsel)))
    claims = evaluate_claims(runs, Tsel)
    (out / "claims.md").write_text(claims_markdown(claims))
    comp = comparison_table(frames, selected)
    (out / "comparison.md").write_text(
        "# The paper's figures next to this run\n\nThe `paper` column is read from the paper's figure axes and text; "
        "`this_run` is computed from the stored runs (|grad Psi| in units of 1e6 as in the paper).\n\n"
        + format_markdown(comp))
    for k in ("table1.md", "results.csv", "results.md", "claims.md", "comparison.md"):
        written[k] = out / k
    echo(f"wrote {len(written)} files to {out}/")
    return written


def write_readings(store, out, T=None, echo=print, run: bool = False, sweep_args=(), top=None,
                   leverage: bool = True) -> Path:
    """readings.md, .csv and the readings figures in ``out`` (:func:`fpirhc.results.readings_report.write_readings`):
    every reading in the store ranked, and with ``run`` the extra runs every claim needs for the leaders and the
    default made first (through the sweep CLI, into ``store``)."""
    from .readings_report import write_readings as _write

    def runner(calls):
        run_sweeps(store, None, sweep_args, echo=echo, sweeps=calls)

    from .readings_report import TOP

    return _write(store, out, T, run=runner if run else None, echo=echo, top=TOP if top is None else top,
                  leverage=leverage)


def update_reproduction(path, out) -> None:
    """Replace the text between the GENERATED markers of ``path`` with the tables of ``out``.

    comparison.md, results.md, claims.md, table1.md, and if present ``horizon_study/horizon_study.md`` and
    ``horizon_study/horizon_leverage.md`` (``analysis/horizon_study.py --out OUT/horizon_study``) and
    ``readings.md`` (``--readings``)."""
    path, out = Path(path), Path(out)
    text = path.read_text()
    if BEGIN not in text or END not in text:
        raise ValueError(f"{path} has no {BEGIN} ... {END} markers")
    body = "\n".join([
        f"_Generated by `python -m fpirhc.paper --reproduction {path.name}` (fpirhc {__version__}) from the "
        "stored runs; do not edit by hand._\n",
        _demote((out / "comparison.md").read_text()),
        _demote((out / "results.md").read_text()),
        _demote((out / "claims.md").read_text()),
        _demote((out / "table1.md").read_text()),
        *([_demote((out / "horizon_study" / "horizon_study.md").read_text())]
          if (out / "horizon_study" / "horizon_study.md").is_file() else []),
        *([_demote((out / "horizon_study" / "horizon_leverage.md").read_text())]
          if (out / "horizon_study" / "horizon_leverage.md").is_file() else []),
        *([_demote((out / "readings.md").read_text())] if (out / "readings.md").is_file() else []),
    ])
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{body}\n{END}{tail}")


def _demote(md: str) -> str:
    """Headings one level deeper (# -> ###) to nest inside REPRODUCTION.md."""
    return "\n".join(("##" + line) if line.startswith("#") else line for line in md.splitlines()) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fpirhc.paper", description=__doc__.split("\n")[0])
    p.add_argument("--store", default=None,
                   help=f"store path (default: OUT/{STORE_SUBDIR}, a store of the paper's own inside --out; "
                        "$FPIRHC_STORE is not used)")
    p.add_argument("--out", default="paper_out", help="output folder (default paper_out/)")
    p.add_argument("--T", type=float, default=None, help="simulated time [s] for every run (default: the presets')")
    p.add_argument("--no-run", action="store_true", help="do not run the sweeps; only read the store")
    p.add_argument("--reproduction", default=None, metavar="FILE",
                   help="also rewrite the generated section of FILE (e.g. REPRODUCTION.md)")
    p.add_argument("--readings", action="store_true",
                   help="also run sweeps/readings_full.yaml and readings_full_target.yaml (every reading of the "
                        "paper's open choices) and the extra runs every claim needs for the top readings and the "
                        "default, and write readings.md / .csv / .png (ranked by fidelity to the figures, main "
                        "effects, Pareto front)")
    p.add_argument("--readings-only", action="store_true",
                   help="with --readings: only the readings study (no paper sweep, figures or tables)")
    p.add_argument("--readings-top", type=int, default=None, metavar="N",
                   help="with --readings: how many leaders of the ranking get the extra runs (default 10)")
    p.add_argument("--no-leverage", action="store_true",
                   help="with --readings: the leaders' extra runs without the leverage study's cells (96 runs of 3 s "
                        "a reading; their three claims stay not measurable)")
    p.add_argument("--sweep-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="extra argument passed to every sweep call (e.g. hydra.launcher.n_jobs=2)")
    a = p.parse_args(argv)
    from ..runs.store import resolve_store

    store = resolve_store(a.store) if a.store else default_store(a.out)
    print(f"store: {store}")
    paper = not (a.readings and a.readings_only)
    if paper and not a.no_run:
        try:
            run_sweeps(store, a.T, a.sweep_arg)
        except RuntimeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if paper:
        write_outputs(store, a.out, a.T)
    if a.readings:
        opts = dict(top=a.readings_top, leverage=not a.no_leverage)
        try:
            if not a.no_run:
                run_sweeps(store, a.T, a.sweep_arg, sweeps=READING_SWEEPS)
            write_readings(store, a.out, a.T, run=not a.no_run, sweep_args=a.sweep_arg, **opts)
        except RuntimeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if a.reproduction:
        update_reproduction(a.reproduction, a.out)
        print(f"updated {a.reproduction}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Analysis of fpirhc runs: tidy loaders, grouped summaries, the paper's claims, and plotting helpers.

This module gathers the results layer's public names in one place (``from fpirhc import analysis`` gives
the same); the code lives in one module per topic:

- :mod:`fpirhc.results.load`: :class:`Frames`, :func:`load` (a store -> frames), :func:`from_results`
  (``Result`` objects -> the same frames, no store needed), :func:`tidy_steps` (per-DoF columns -> long
  format), :func:`select_run` (the run of a scenario preset), :func:`run_config`, :func:`check_files`
  (marks the runs whose stored files cannot be read);
- :mod:`fpirhc.results.summary`: :func:`summary_table` (grouped metrics; unlike runs are never averaged
  together), :func:`format_markdown` and the ``summary`` command (:func:`main`);
- :mod:`fpirhc.results.claims`: :func:`evaluate_claims` (the paper's qualitative claims from the runs
  table), :func:`claims_markdown` and their thresholds;
- :mod:`fpirhc.results.figures`: one ``plot_fig*`` helper per paper figure (2-10) and :func:`plot_figure`,
  which :mod:`fpirhc.paper` uses.

Everything works on pandas DataFrames with the store's columns (see :mod:`fpirhc.runs.store`): ``runs``,
one row per run (``run_id``, ``status``, every config value under its dotted name, every scalar of
``Result.summary``, provenance); ``steps`` / ``horizons``, the Result tables plus ``run_id``.

CLI::

    python -m fpirhc.analysis summary [--store PATH] [--by horizon,optimizer.iterations]
                                      [--metrics rms_error,delay_q1] [--where scenario=fig9]
"""
from __future__ import annotations

import sys

from .claims import (ADAPTIVE_GAIN_MIN, CLAIM_SCENARIOS, CONTRADICTED, DELAY_MIN_S, EIG_SPAN_MIN_DECADES,
                     EXTRA_RUNS, GRAD_RATIO_MAX, HORIZON_DELAY_REL, HORIZON_RMS_REL, NOT_MEASURABLE, SUPPORTED,
                     TAMING_REL_TOL, _num, claims_markdown, evaluate_claims)
from .figures import (FIGURES, PAPER_EIGENVALUES, _eig_matrix, _footer, _plt, plot_fig2, plot_fig3, plot_fig4,
                      plot_fig5, plot_fig6, plot_fig7, plot_fig8, plot_fig9, plot_fig10, plot_figure)
from .fidelity import fidelity_table, figure_axes, with_fidelity
from .leverage import leverage_table
from .load import (UNREADABLE, Frames, check_files, config_columns, from_results, load, run_config, runs_row,
                   select_run, tidy_steps)
from .summary import (COUNT_COLUMNS, DEFAULT_METRICS, MixedRunsError, _fmt, differing_keys, format_markdown, main,
                      summary_table)

__all__ = ["Frames", "load", "from_results", "runs_row", "tidy_steps", "config_columns", "summary_table",
           "format_markdown", "select_run", "run_config", "evaluate_claims", "claims_markdown",
           "CLAIM_SCENARIOS", "DEFAULT_METRICS", "FIGURES", "plot_figure",
           "plot_fig2", "plot_fig3", "plot_fig4", "plot_fig5", "plot_fig6", "plot_fig7", "plot_fig8",
           "plot_fig9", "plot_fig10", "main", "DELAY_MIN_S", "HORIZON_DELAY_REL", "HORIZON_RMS_REL", "EXTRA_RUNS",
           "SUPPORTED", "CONTRADICTED", "NOT_MEASURABLE", "TAMING_REL_TOL", "ADAPTIVE_GAIN_MIN",
           "GRAD_RATIO_MAX", "EIG_SPAN_MIN_DECADES", "PAPER_EIGENVALUES", "check_files", "UNREADABLE",
           "differing_keys", "MixedRunsError", "COUNT_COLUMNS", "fidelity_table", "figure_axes", "with_fidelity",
           "leverage_table"]

_PRIVATE = (_eig_matrix, _fmt, _footer, _num, _plt)
"""Helpers the paper tables and older callers reach through this module (kept importable from here)."""

if __name__ == "__main__":
    sys.exit(main())

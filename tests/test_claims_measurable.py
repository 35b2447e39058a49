"""Claims the runs given cannot measure say "not measurable" (issue 28), and claims.md has no empty placeholder.

Constructed runs rows as tests/test_signed_delay.py builds them. Before (main at e96b3f3, measured with these
rows): fig9 at T = 0.5 (the PID switch at 1 s never reached) with the t_switch = 0 run ok said "contradicted";
a delay at the edge of the lags the cross-correlation searches counted as measured; a claim without a value
printed "5 ms:  s (rms  m)".
"""
import re

import pandas as pd
import pytest

from fpirhc.results import claims as C
from fpirhc.runs.config import flatten
from fpirhc.runs.scenarios import SCENARIOS

PID = "PID from the start diverges, PD then PID does not"


def _row(scenario, T, run_id, status="ok", **kw):
    cfg = flatten(SCENARIOS[scenario])
    cfg["T"] = T
    return {**cfg, "run_id": run_id, "status": status, "rms_error": 0.1, "t_end": T, "dt": 1e-3,
            "n_steps": int(round(T / 1e-3)) + 1, **kw}


def _claims(rows, T):
    return C.evaluate_claims(pd.DataFrame(rows), T).set_index("claim")


def test_the_pid_claim_is_not_measurable_before_the_switch():
    rows = [_row("fig9", 0.5, "pd"), _row("fig9", 0.5, "pid", **{"tracking.t_switch": 0.0})]
    c = _claims(rows, 0.5).loc[PID]
    assert c["verdict"] == C.NOT_MEASURABLE and "ends before its switch at t_switch = 1 s" in c["value"], c["value"]
    rows = [_row("fig9", 2.0, "pd"), _row("fig9", 2.0, "pid", **{"tracking.t_switch": 0.0})]
    assert _claims(rows, 2.0).loc[PID, "verdict"] == C.CONTRADICTED  # past the switch, the same runs: measured
    rows[1]["status"] = "diverged"
    assert _claims(rows, 2.0).loc[PID, "verdict"] == C.SUPPORTED


@pytest.mark.parametrize("d, verdict", [(0.25, C.NOT_MEASURABLE), (0.249, C.SUPPORTED), (0.02, C.SUPPORTED)])
def test_a_delay_at_the_edge_of_the_searched_lags_is_not_measured(d, verdict):
    """At T = 0.5 the cross-correlation searches lags up to 250 steps: a lag of 250 ms (the edge) may be any lag beyond."""
    rows = [_row("fig4", 0.5, "f4", delay_q1=d, delay_q2=d)]
    assert _claims(rows, 0.5).loc["fig4: tracking the optimised trajectory accumulates a delay", "verdict"] == verdict


def test_claims_md_has_no_empty_placeholder():
    rows = [_row("fig9", 0.5, "pd"), _row("fig4", 0.5, "f4")]
    md = C.claims_markdown(C.evaluate_claims(pd.DataFrame(rows), 0.5))
    assert not re.search(r":\s+s \(rms\s+m\)|\(\s*\)| ms:\s+s", md), md
    assert "n/a" in md

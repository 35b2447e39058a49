"""Signed delays (issue 23): a lead is reported as a lead, and every claim that speaks of a delay needs q
lagging qN. Constructed signals with a known lag or lead, and constructed runs rows for each reviewed claim."""
import math

import numpy as np
import pandas as pd
import pytest

from fpirhc.method.result import tracking_delay
from fpirhc.results import claims as C
from fpirhc.results import leverage as L
from fpirhc.results.delays import DELAY_MIN_S, delay_reduced, dof_delays, lags, mean_delay
from fpirhc.runs.config import flatten
from fpirhc.runs.scenarios import SCENARIOS

DT = 1e-3


def _signal(shift_s: float, T: float = 2.0):
    """(reference, signal): a two-tone reference and the same signal shifted by shift_s (positive: later)."""
    t = np.arange(0, T, DT)
    f = lambda x: np.sin(2 * np.pi * 1.3 * x) + 0.4 * np.sin(2 * np.pi * 0.7 * x + 0.3)  # noqa: E731
    return f(t), f(t - shift_s)


@pytest.mark.parametrize("shift", [0.012, -0.022, 0.0, 0.05, -0.05])
def test_tracking_delay_is_signed_positive_for_a_lag_negative_for_a_lead(shift):
    ref, sig = _signal(shift)
    assert tracking_delay(ref, sig, DT) == pytest.approx(shift, abs=DT / 2)


def _row(scenario="fig4", d1=0.0, d2=0.0, **kw):
    """A runs row of the preset ``scenario`` (T = 2) with the given signed delays."""
    cfg = flatten(SCENARIOS[scenario])
    cfg["T"] = kw.pop("T", 2.0)
    row = {**cfg, "run_id": kw.pop("run_id", f"{scenario}-{d1}-{d2}"), "status": "ok", "delay_q1": d1,
           "delay_q2": d2, "rms_error": 0.1, **kw}
    return row


def _claim(runs, name):
    c = C.evaluate_claims(pd.DataFrame(runs), 2.0).set_index("claim")
    return c.loc[name]


DELAY_CLAIM = "fig4: tracking the optimised trajectory accumulates a delay"


def test_the_issue_case_a_lead_of_q1_is_not_a_delay():
    # fig4 backward/force on main: q1 leads by 22 ms, q2 lags by 2 ms; mean |delay| 12 ms called it supported
    c = _claim([_row(d1=-0.022, d2=0.002)], DELAY_CLAIM)
    assert c["verdict"] == C.CONTRADICTED
    assert "q1 -0.022" in c["value"] and "q2 +0.002" in c["value"]
    assert mean_delay(pd.Series({"delay_q1": -0.022, "delay_q2": 0.002})) == pytest.approx(-0.010)


@pytest.mark.parametrize("d1, d2, verdict", [
    (0.012, 0.008, C.SUPPORTED),        # a known lag on both DoFs, mean 10 ms > 5 ms
    (0.004, 0.003, C.CONTRADICTED),     # lags, but below the threshold
    (-0.012, -0.008, C.CONTRADICTED),   # a known lead on both: not a delay however large
    (0.030, -0.001, C.CONTRADICTED),    # one DoF leads: "a delay was produced" needs both behind
    (float("nan"), 0.01, C.NOT_MEASURABLE),
])
def test_the_fig4_delay_claim_needs_every_dof_lagging(d1, d2, verdict):
    assert _claim([_row(d1=d1, d2=d2)], DELAY_CLAIM)["verdict"] == verdict


def test_lags_and_delay_reduced_on_known_values():
    assert lags({"delay_q1": 0.006, "delay_q2": 0.006}, DELAY_MIN_S) is True
    assert lags({"delay_q1": 0.006, "delay_q2": -0.0001}, DELAY_MIN_S) is False
    assert lags({"delay_q1": math.nan, "delay_q2": 0.01}, DELAY_MIN_S) is None
    assert lags(None, DELAY_MIN_S) is None
    assert dof_delays({"delay_q2": 2.0, "delay_q1": 1.0, "delay_qx": 5.0}) == [1.0, 2.0]
    assert delay_reduced(0.010, 0.002, 0.9) and delay_reduced(0.010, -0.008, 0.9)
    assert not delay_reduced(0.010, -0.0095, 0.9)  # a lead as large as the lag is the same slip
    assert not delay_reduced(0.010, 0.0095, 0.9) and not delay_reduced(0.010, math.nan, 0.9)


def _horizon_runs(scenario, d6, d20):
    base = _row(scenario, *d6, run_id=f"{scenario}-6")
    return [base, _row(scenario, *d20, horizon=20, run_id=f"{scenario}-20")]


@pytest.mark.parametrize("d6, d20, verdict", [
    ((0.02, 0.02), (0.005, 0.005), C.SUPPORTED),          # a lag reduced
    ((0.02, 0.02), (-0.019, -0.019), C.CONTRADICTED),     # turned into a lead of the same size
    ((0.02, 0.02), (-0.005, -0.005), C.SUPPORTED),        # a small lead: the slip is smaller
    ((0.02, 0.02), (0.03, 0.03), C.CONTRADICTED),         # grew
    ((-0.02, -0.02), (0.0, 0.0), C.NOT_MEASURABLE),       # N = 6 leads: no delay to reduce
    ((0.03, -0.02), (0.0, 0.0), C.NOT_MEASURABLE),        # mean |delay| 25 ms, but q2 leads
])
def test_the_horizon_delay_claims_reduce_a_lag_not_a_lead(d6, d20, verdict):
    for s in ("fig4", "fig9"):
        assert _claim(_horizon_runs(s, d6, d20), f"{s}: a longer horizon reduces the delay")["verdict"] == verdict


def _lev(N, hdt, rule, d, status="ok"):
    ov = {"horizon": N, "horizon_dt": 0.0 if hdt == 1e-3 else hdt, "optimizer.rule": rule, "q0_offset": [0.0, 0.0]}
    cfg = flatten(SCENARIOS["fig9"])
    cfg.update(T=L.LEVERAGE_T, **ov)
    return {**cfg, "run_id": f"lev-{N}-{hdt}-{rule}", "status": status, "delay_q1": d[0], "delay_q2": d[1],
            "rms_error": 0.1}


@pytest.mark.parametrize("d5, dlong, verdict", [
    ((0.02, 0.01), (0.001, 0.002), C.SUPPORTED),
    ((0.02, 0.01), (-0.02, -0.02), C.CONTRADICTED),   # a lead of 20 ms is no improvement on a lag of 15
    ((-0.02, -0.01), (0.0, 0.0), C.NOT_MEASURABLE),   # the 5 ms span leads: nothing to reduce
])
def test_the_leverage_delay_claim_is_signed(d5, dlong, verdict):
    runs = pd.DataFrame([_lev(6, 1e-3, "transpose", d5), _lev(40, 0.025, "transpose", dlong)])
    c = C.evaluate_claims(runs, 2.0).set_index("claim")
    assert c.loc["fig9: a longer horizon reduces the delay, with the paper's iteration (transpose, 21 steps)",
                 "verdict"] == verdict


def test_leverage_table_reports_the_signed_mean_delay():
    runs = pd.DataFrame([_lev(6, 1e-3, "transpose", (-0.02, -0.01))])
    t = L.leverage_table(runs, scenarios=("fig9",))
    cell = t[(t["horizon"] == 6) & (t["horizon_dt"] == 0.001) & (t["rule"] == "transpose") & (t["mode"] == "track")
             & (t["start"] == "on the nominal")]
    assert cell["delay"].iloc[0] == pytest.approx(-0.015)


def test_constructed_rows_are_selected_as_the_presets():
    # the rows above carry the presets' configs, so the claims select them (guards the tests' own set-up)
    c = C.evaluate_claims(pd.DataFrame([_row(d1=0.01, d2=0.01)]), 2.0).set_index("claim")
    assert c.loc[DELAY_CLAIM, "runs"] == "fig4-0.01-0.01"

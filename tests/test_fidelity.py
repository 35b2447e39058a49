"""Fidelity against the paper's figure axes: the scorer on constructed ranges, the runs-table columns."""
import math

import numpy as np
import pandas as pd
import pytest

import fpirhc
from fpirhc.results import fidelity as FI
from fpirhc.runs.store import result_row


@pytest.mark.parametrize("lo, hi, verdict", [
    (-0.15, 0.2, FI.INSIDE),          # the axis' own size
    (-0.07, 0.05, FI.INSIDE),         # within half a decade below (0.07 / 0.2 = 10^-0.46)
    (-1e-6, 5e-7, FI.TOO_SMALL),      # the paper's F_opt missed by 5 decades
    (-3.0, 1.0, FI.TOO_LARGE),        # 15 x the axis
    (0.0, 0.0, FI.TOO_SMALL),
    (float("nan"), float("nan"), FI.MISSING),
])
def test_score_on_constructed_ranges(lo, hi, verdict):
    d, v = FI.score_quantity(lo, hi, -0.2, 0.2)
    assert v == verdict
    if verdict == FI.INSIDE:
        assert abs(d) <= FI.FIDELITY_TOL_DECADES
    if verdict == FI.TOO_SMALL and hi:
        assert d == pytest.approx(math.log10(1e-6 / 0.2))
    if verdict == FI.TOO_LARGE:
        assert d == pytest.approx(math.log10(3.0 / 0.2))


def test_every_quantity_names_a_recorded_signal_and_a_known_scenario():
    axes = FI.figure_axes()
    assert len(axes) >= 20 and (axes["lo"] < axes["hi"]).all()
    assert set(axes["scenario"]) <= set(fpirhc.SCENARIOS)
    r = fpirhc.simulate("fig9", T=0.05)
    for sig in axes["signal"]:
        lo, hi = FI._measured(r.summary, sig)
        assert math.isfinite(hi), sig


def test_runs_table_gains_a_score_per_run():
    rows = []
    for s, T in (("fig9", 0.05), ("free_coupled", 0.5), ("fig4", 0.02)):
        res = fpirhc.simulate(s, T=T)
        row = result_row(res.config, res, status=res.status.value)
        row["run_id"] = s
        rows.append(row)
    runs = FI.with_fidelity(pd.DataFrame(rows))
    by = runs.set_index("run_id")
    assert by.loc["fig9", "fidelity_n"] == 3 and by.loc["free_coupled", "fidelity_n"] == 4
    assert by.loc["fig4", "fidelity_n"] == 0 and np.isnan(by.loc["fig4", "fidelity_score"])
    # the score is the fraction of the scenario's quantities inside, recomputed from the table
    t = FI.fidelity_table(runs[runs["run_id"] == "fig9"])
    assert by.loc["fig9", "fidelity_score"] == pytest.approx(np.mean(t["verdict"] == FI.INSIDE))
    # fig10's F_opt axis (-4 .. 2 N) against the transpose rule's ~1e-6 N: too small by decades
    f = t[t["quantity"] == "F_opt [N]"].iloc[0]
    assert f["verdict"] == FI.TOO_SMALL and f["decades"] < -3

"""The readings study end to end in a short configuration: the sweep, the ranking, the figure (issue 9)."""
import subprocess
import sys

import pandas as pd
import pytest

from fpirhc.results import paper as P
from fpirhc.results.readings import readings_table
from fpirhc.runs.store import read_runs


@pytest.mark.slow
def test_short_readings_sweep_is_ranked_against_the_papers_figures(tmp_path):
    store = tmp_path / "store"
    args = ["sweep=readings", "T=0.05", "scenario=fig9,fig5", "optimizer.block=all,qFl",
            "optimizer.rule=transpose,newton_bounded", "optimizer.warm_start=none", "chain=plant", f"store={store}"]
    p = subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = read_runs(store)
    assert len(runs) == 8
    md = P.write_readings(store, tmp_path / "out", T=0.05, echo=lambda *_: None)
    table = pd.read_csv(tmp_path / "out" / "readings.csv")
    assert len(table) == 4  # 2 scopes x 2 rules, each over fig9 and fig5
    assert table["fidelity"].is_monotonic_decreasing
    assert {"fidelity_fig9", "fidelity_fig5", "claims_supported", "max_abs_F_opt_fig9"} <= set(table.columns)
    # the scores are those of the runs: recompute one from the runs table
    t, claims = readings_table(runs, 0.05)
    assert list(t["reading"]) == list(table["reading"])
    # fig4, fig5_nonadaptive and fig7 are not run: no reading is complete, so none is judged on the claims
    assert not t["complete"].any() and claims == {} and t["claims_supported"].isna().all()
    text = md.read_text()
    assert "# Which reading reproduces the paper?" in text and "No reading has every scenario run." in text
    assert (tmp_path / "out" / "readings.png").stat().st_size > 1000
    # the qFl scope moves the forces by orders of magnitude more than the whole-vector step (fig9, transpose)
    by = t.set_index("reading")
    tail = " scale=acceleration velocity=forward target=scenario"
    assert (by.loc["block=qFl rule=transpose warm_start=none chain=plant integral_ref=track" + tail, "max_abs_F_opt_fig9"]
            > 1e3 * by.loc["block=all rule=transpose warm_start=none chain=plant integral_ref=track" + tail,
                           "max_abs_F_opt_fig9"])


@pytest.mark.slow
def test_short_constraint_readings_sweep_joins_the_ranking(tmp_path):
    store = tmp_path / "store"
    args = ["sweep=readings_constraint", "T=0.05", "scenario=fig4", "constraint.scale=acceleration,position",
            "constraint.velocity=forward,central", "optimizer.rule=transpose", f"store={store}"]
    p = subprocess.run([sys.executable, "-m", "fpirhc.sweep", *args], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = read_runs(store)
    t, _ = readings_table(runs, 0.05)
    assert len(t) == 4 and set(t["constraint.velocity"]) == {"forward", "central"}
    assert set(t["constraint.scale"]) == {"acceleration", "position"}
    # the velocity difference moves fig4's closed loop (it tracks qOpt, the constraint's own trajectory)
    acc = runs[runs["constraint.scale"] == "acceleration"].set_index("constraint.velocity")["rms_error"]
    assert acc["forward"] != acc["central"]

"""Summaries never average unlike runs: every config key that differs inside a group becomes a grouping key (or
the table is refused, naming the keys); diverged, failed and unreadable runs are counted but not averaged unless
asked; a run whose stored files cannot be read is shown as unreadable (issue 13)."""
from __future__ import annotations

import io
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import fpirhc
from fpirhc.results import analysis as A
from fpirhc.results import summary as S
from fpirhc.runs.config import flatten
from fpirhc.runs.scenarios import SCENARIOS, scenario_config

ENV = {**os.environ, "MPLBACKEND": "Agg"}


def row(scenario, run_id, status="ok", **values):
    over = {k: v for k, v in values.items() if k in flatten(SCENARIOS[scenario])}
    r = {"run_id": run_id, "status": status, "error": ""}
    r.update({k: tuple(v) if isinstance(v, list) else v for k, v in flatten(scenario_config(scenario, **over)).items()})
    r.update({k: v for k, v in values.items() if k not in over})
    return r


def mixed_fig9():
    """The issue's fig9 / N = 6 group: several T, several step rules, one diverged run with a huge ratio."""
    return pd.DataFrame([
        row("fig9", "a", rms_error=1.0, grad_ratio_median=0.5),
        row("fig9", "b", rms_error=3.0, grad_ratio_median=0.7),
        row("fig9", "c", rms_error=2.0, grad_ratio_median=0.4, T=0.5),
        row("fig9", "d", rms_error=4.0, grad_ratio_median=0.1, T=0.5, **{"optimizer.rule": "lm"}),
        row("fig9", "e", status="diverged", rms_error=50.0, grad_ratio_median=2.56e52, T=0.5,
            **{"tracking.t_switch": 0.0}),
        row("fig9", "f", rms_error=9.0, grad_ratio_median=0.9, horizon=10),
    ])


def test_differing_keys_are_added_to_the_grouping():
    t = A.summary_table(mixed_fig9(), by=["scenario", "horizon"], metrics=["rms_error", "grad_ratio_median"])
    assert t.attrs["split_by"] == ["T", "optimizer.rule", "tracking.t_switch"]
    assert list(t.columns[:5]) == ["scenario", "horizon", "T", "optimizer.rule", "tracking.t_switch"]
    g = t.set_index(["horizon", "T", "optimizer.rule", "tracking.t_switch"])
    assert g.loc[(6, 6.0, "transpose", 1.0), "rms_error"] == pytest.approx(2.0)  # a and b: alike
    assert g.loc[(6, 6.0, "transpose", 1.0), "n_runs"] == 2
    assert g.loc[(6, 0.5, "transpose", 1.0), "rms_error"] == pytest.approx(2.0)
    assert g.loc[(6, 0.5, "lm", 1.0), "rms_error"] == pytest.approx(4.0)
    assert g.loc[(10, 6.0, "transpose", 1.0), "n_runs"] == 1
    assert int(t["n_runs"].sum()) == 6
    # no row mixes values of a key that differs
    assert t["grad_ratio_median"].max() < 1.0


def test_diverged_runs_are_counted_but_not_averaged_unless_asked():
    t = A.summary_table(mixed_fig9(), by=["scenario", "horizon"], metrics=["rms_error", "grad_ratio_median"])
    d = t[t["tracking.t_switch"] == 0.0].iloc[0]
    assert d["n_runs"] == 1 and d["n_diverged"] == 1 and d["n_ok"] == 0
    assert np.isnan(d["rms_error"]) and np.isnan(d["grad_ratio_median"])
    t2 = A.summary_table(mixed_fig9(), by=["scenario", "horizon"], metrics=["grad_ratio_median"],
                         include=("ok", "diverged"))
    assert t2[t2["tracking.t_switch"] == 0.0].iloc[0]["grad_ratio_median"] == pytest.approx(2.56e52)
    assert t2.attrs["include"] == ["ok", "diverged"]


def test_refusing_names_the_keys_and_pooling_is_explicit():
    with pytest.raises(S.MixedRunsError, match="T, optimizer.rule, tracking.t_switch"):
        A.summary_table(mixed_fig9(), by=["scenario", "horizon"], split=False)
    pooled = A.summary_table(mixed_fig9(), by=["scenario", "horizon"], metrics=["rms_error"], pool="all")
    assert list(pooled.columns[:2]) == ["scenario", "horizon"] and len(pooled) == 2
    assert pooled.set_index("horizon").loc[6, "rms_error"] == pytest.approx(np.mean([1.0, 3.0, 2.0, 4.0]))
    some = A.summary_table(mixed_fig9(), by=["scenario", "horizon"], metrics=["rms_error"], pool=["T"])
    assert some.attrs["split_by"] == ["optimizer.rule", "tracking.t_switch"]
    # alike runs: nothing added, nothing refused
    alike = mixed_fig9().iloc[:2]
    assert A.summary_table(alike, by=["scenario"], split=False).attrs["split_by"] == []


def test_unreadable_status_is_counted_and_left_out():
    runs = mixed_fig9()
    runs.loc[runs["run_id"] == "b", "status"] = A.UNREADABLE
    t = A.summary_table(runs, by=["scenario", "horizon"], metrics=["rms_error"])
    g = t.set_index(["horizon", "T", "optimizer.rule", "tracking.t_switch"]).loc[(6, 6.0, "transpose", 1.0)]
    assert g["n_runs"] == 2 and g["n_ok"] == 1 and g["n_unreadable"] == 1
    assert g["rms_error"] == pytest.approx(1.0)


# ------------------------------------------------------------------ against a real store

def _write(st, store_mod, scenario, **over):
    cfg = scenario_config(scenario, **over)
    res = fpirhc.simulate_config(cfg)
    rid = store_mod.run_id(cfg)
    st.write(rid, store_mod.result_row(cfg, res, status=res.status.value), res.steps, res.horizons)
    return rid, res


@pytest.fixture(scope="module")
def mixed_store(tmp_path_factory):
    """fig9 at N = 6 with two T and two step rules, and one run whose steps file gets a zeroed block mid-file."""
    from fpirhc.runs import store as store_mod

    path = tmp_path_factory.mktemp("mixed")
    st = store_mod.Store(path)
    ids = {}
    ids["short"] = _write(st, store_mod, "fig9", T=0.05)
    ids["longer"] = _write(st, store_mod, "fig9", T=0.08)
    ids["lm"] = _write(st, store_mod, "fig9", T=0.05, **{"optimizer.rule": "lm"})
    ids["damaged"] = _write(st, store_mod, "fig4", T=0.08)
    f = st.data_file("steps", ids["damaged"][0])
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid - 2048: mid + 2048] = bytes(4096)  # the footer stays intact
    f.write_bytes(bytes(data))
    return path, ids


def test_check_files_marks_the_damaged_run(mixed_store):
    from fpirhc.runs.store import Store

    path, ids = mixed_store
    runs = Store(path).runs()
    before = runs.copy()
    checked = A.check_files(runs, path)
    st = dict(zip(checked["run_id"], checked["status"]))
    assert st[ids["damaged"][0]] == A.UNREADABLE
    assert all(st[ids[k][0]] == "ok" for k in ("short", "longer", "lm"))
    err = checked.set_index("run_id").loc[ids["damaged"][0], "error"]
    assert "steps file" in err and "\n" not in err
    pd.testing.assert_frame_equal(runs, before)  # the input is not modified


def test_summary_cli_splits_unlike_runs_and_shows_unreadable(mixed_store):
    path, ids = mixed_store
    out = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--format", "csv",
                          "--metrics", "rms_error"], capture_output=True, text=True, env=ENV, timeout=300)
    assert out.returncode == 0, out.stderr
    t = pd.read_csv(io.StringIO(out.stdout))
    assert list(t.columns) == ["scenario", "horizon", "T", "optimizer.rule", "n_runs", "n_ok", "n_diverged",
                               "n_failed", "n_unreadable", "rms_error"]
    assert len(t) == 4 and (t["n_runs"] == 1).all()
    f9 = t[t["scenario"] == "fig9"].set_index(["T", "optimizer.rule"])
    assert f9.loc[(0.05, "lm"), "rms_error"] == pytest.approx(ids["lm"][1].summary["rms_error"], rel=1e-9)
    assert f9.loc[(0.08, "transpose"), "rms_error"] == pytest.approx(ids["longer"][1].summary["rms_error"], rel=1e-9)
    f4 = t[t["scenario"] == "fig4"].iloc[0]
    assert f4["n_unreadable"] == 1 and f4["n_ok"] == 0 and np.isnan(f4["rms_error"])
    assert f"run {ids['damaged'][0]} is unreadable" in out.stderr
    assert "also grouped by T, optimizer.rule" in out.stderr
    # --strict refuses, naming the keys; --pool all averages as told
    strict = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--strict",
                             "--where", "scenario=fig9"], capture_output=True, text=True, env=ENV, timeout=300)
    assert strict.returncode == 2 and "T, optimizer.rule" in strict.stderr and strict.stdout == ""
    pooled = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--format",
                             "csv", "--metrics", "rms_error", "--pool", "all", "--where", "scenario=fig9"],
                            capture_output=True, text=True, env=ENV, timeout=300)
    assert pooled.returncode == 0, pooled.stderr
    p = pd.read_csv(io.StringIO(pooled.stdout))
    assert len(p) == 1 and p["n_runs"].iloc[0] == 3
    assert p["rms_error"].iloc[0] == pytest.approx(np.mean([ids[k][1].summary["rms_error"]
                                                            for k in ("short", "longer", "lm")]), rel=1e-9)
    bad = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--include",
                          "nonsense"], capture_output=True, text=True, env=ENV, timeout=300)
    assert bad.returncode == 2 and "nonsense" in bad.stderr


def test_summary_cli_bad_where_is_one_line_exit_2(mixed_store):
    path, _ = mixed_store
    for where in ("nope=1", "scenario"):
        res = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--where",
                              where], capture_output=True, text=True, env=ENV, timeout=300)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "--where" in res.stderr, res.stderr
    none = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--where",
                           "scenario=fig5"], capture_output=True, text=True, env=ENV, timeout=300)
    assert none.returncode == 1 and "match --where scenario=fig5" in none.stderr

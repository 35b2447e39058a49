"""fpirhc.analysis: tidy loaders, grouped summaries, run selection, claims, figure helpers, summary CLI."""
from __future__ import annotations

import os
import subprocess
import sys

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest

import fpirhc
from fpirhc.results import analysis as A
from fpirhc.runs.config import flatten
from fpirhc.runs.scenarios import SCENARIOS, scenario_config


# ------------------------------------------------------------------ helpers

def preset_row(scenario, run_id, status="ok", **values):
    """A runs-table row with the contract's columns: the preset's flat config plus given metrics."""
    over = {k: v for k, v in values.items() if k in flatten(SCENARIOS[scenario])}
    metrics = {k: v for k, v in values.items() if k not in over}
    row = {"run_id": run_id, "status": status, "error": ""}
    row.update(flatten(scenario_config(scenario, **over)))
    for k, v in row.items():
        if isinstance(v, list):
            row[k] = tuple(v)  # the store returns list-valued config columns as tuples
    row.update(metrics)
    return row


def paper_runs(**changes):
    """A runs table in which every claim is supported; ``changes`` = {run_id: {column: value}}."""
    rows = [
        preset_row("fig4", "a4", rms_error=0.10, delay_q1=0.03, delay_q2=0.02),
        preset_row("fig4_untamed", "a4u", rms_error=0.105, delay_q1=0.03, delay_q2=0.02),
        preset_row("fig5_nonadaptive", "a5n", rms_error=1.0, delay_q1=0.0, delay_q2=0.0),
        preset_row("fig5", "a5", rms_error=0.2, grad_ratio_median=0.8, grad_before_median=2e6,
                   grad_after_median=1.6e6, grad_reduced_fraction=0.9),
        preset_row("fig7", "a7", grad_ratio_median=0.5, eig_span_decades=14.0, eig_max=1e14, eig_min=1.0),
        preset_row("fig9", "a9", rms_error=0.3, grad_ratio_median=0.3, eig_span_decades=12.0,
                   delay_q1=0.02, delay_q2=0.02, t_end=5.999),
        preset_row("fig9", "a9pid", status="diverged", rms_error=50.0, t_end=0.7, **{"tracking.t_switch": 0.0}),
        preset_row("fig4", "a4h10", rms_error=0.07, delay_q1=0.02, delay_q2=0.01, horizon=10),
        preset_row("fig4", "a4h20", rms_error=0.05, delay_q1=0.01, delay_q2=0.005, horizon=20),
        preset_row("fig9", "a9h10", rms_error=0.2, delay_q1=0.01, delay_q2=0.01, horizon=10),
        preset_row("fig9", "a9h20", rms_error=0.1, delay_q1=0.005, delay_q2=0.005, horizon=20),
    ]
    for r in rows:
        r.update(changes.get(r["run_id"], {}))
    return pd.DataFrame(rows)


def verdicts(claims):
    return dict(zip(claims["claim"], claims["verdict"]))


@pytest.fixture(scope="module")
def short_results():
    out = {}
    for s, T in (("free_decoupled", 1.0), ("free_coupled", 1.0), ("fig4", 0.1), ("fig4_untamed", 0.1),
                 ("fig5_nonadaptive", 0.1), ("fig5", 0.1), ("fig7", 0.05), ("fig9", 0.1)):
        out[f"id-{s}"] = fpirhc.simulate(s, T=T)
    return out


# ------------------------------------------------------------------ tidy loaders

def test_tidy_steps_long_format_matches_wide(short_results):
    fr = A.from_results({"r9": short_results["id-fig9"]})
    wide = fr.steps
    long = A.tidy_steps(wide)
    assert set(long["dof"]) == {1, 2}
    assert len(long) == 2 * len(wide)
    for j in (1, 2):
        part = long[long["dof"] == j]
        np.testing.assert_array_equal(part["q"].to_numpy(), wide[f"q{j}"].to_numpy())
        np.testing.assert_array_equal(part["F_opt"].to_numpy(), wide[f"F_opt{j}"].to_numpy())
        np.testing.assert_array_equal(part["d1q"].to_numpy(), wide[f"d1q{j}"].to_numpy())
    assert {"q", "qN", "r_des", "r_def", "r_est", "q_track", "lam", "run_id"} <= set(long.columns)
    assert "q1" not in long.columns and "F_opt2" not in long.columns


def test_from_results_runs_table_has_contract_columns(short_results):
    fr = A.from_results(short_results)
    runs = fr.runs
    for col in ("run_id", "status", "scenario", "horizon", "T", "optimizer.iterations", "cost.alpha_c",
                "tracking.adaptive", "rms_error_q1", "delay_q1", "grad_after_median", "eig_span_decades"):
        assert col in runs.columns, col
    assert "message" not in runs.columns
    r9 = runs.set_index("run_id").loc["id-fig9"]
    assert r9["rms_error"] == pytest.approx(short_results["id-fig9"].summary["rms_error"])
    assert set(fr.steps["run_id"]) == set(short_results)


# ------------------------------------------------------------------ grouped summaries

def test_summary_table_groups_and_means():
    rows = []
    for i, (h, it, rule, err, st) in enumerate([(6, 21, "transpose", 1.0, "ok"), (6, 21, "transpose", 3.0, "ok"),
                                                (6, 5, "lm", 0.5, "ok"), (10, 21, "transpose", 7.0, "diverged"),
                                                (10, 21, "transpose", np.nan, "failed")]):
        rows.append(preset_row("fig9", f"r{i}", status=st, rms_error=err, horizon=h,
                               **{"optimizer.iterations": it, "optimizer.rule": rule}))
    runs = pd.DataFrame(rows)
    # diverged runs are left out of the metrics unless asked for (issue 13): asked for here
    t = A.summary_table(runs, by=["horizon", "optimizer.iterations", "optimizer.rule"], metrics=["rms_error"],
                        include=("ok", "diverged"))
    assert list(t.columns[:3]) == ["horizon", "optimizer.iterations", "optimizer.rule"]
    assert len(t) == 3
    g = t.set_index(["horizon", "optimizer.iterations", "optimizer.rule"])
    assert g.loc[(6, 21, "transpose"), "rms_error"] == pytest.approx(2.0)
    assert g.loc[(6, 21, "transpose"), "n_runs"] == 2
    assert g.loc[(6, 5, "lm"), "rms_error"] == pytest.approx(0.5)
    assert g.loc[(10, 21, "transpose"), "n_diverged"] == 1 and g.loc[(10, 21, "transpose"), "n_failed"] == 1
    assert g.loc[(10, 21, "transpose"), "rms_error"] == pytest.approx(7.0)  # the failed run has no metric
    # runs of different iterations / rules are split unless pooled explicitly (issue 13): pooled here
    t_max = A.summary_table(runs, by=["horizon"], metrics=["rms_error"], agg="max",
                            pool=("optimizer.iterations", "optimizer.rule"))
    assert t_max.set_index("horizon").loc[6, "rms_error"] == pytest.approx(3.0)
    with pytest.raises(KeyError, match="optimizer.iteration"):
        A.summary_table(runs, by=["optimizer.iteration"])


def test_summary_table_groups_on_list_columns():
    runs = pd.DataFrame([preset_row("fig9", "a", rms_error=1.0, q0_offset=[0.01, 0.0]),
                         preset_row("fig9", "b", rms_error=3.0, q0_offset=[0.0, 0.0]),
                         preset_row("fig9", "c", rms_error=5.0, q0_offset=[0.01, 0.0])])
    t = A.summary_table(runs, by=["q0_offset"], metrics=["rms_error"])
    assert sorted(t["rms_error"]) == [3.0, 3.0] and sorted(t["n_runs"]) == [1, 2]


def test_format_markdown_is_a_table():
    md = A.format_markdown(pd.DataFrame({"a": [1, 2], "b": [0.123456, np.nan], "c": ["x|y", "z"]}))
    lines = md.strip().splitlines()
    assert lines[0] == "| a | b | c |" and lines[1] == "|---|---|---|"
    assert lines[2] == "| 1 | 0.1235 | x\\|y |" and lines[3] == "| 2 |  | z |"


# ------------------------------------------------------------------ run selection

def test_select_run_matches_preset_and_overrides():
    runs = paper_runs()
    assert A.select_run(runs, "fig9")["run_id"] == "a9"
    assert A.select_run(runs, "fig9", horizon=20)["run_id"] == "a9h20"
    assert A.select_run(runs, "fig9", **{"tracking.t_switch": 0.0})["run_id"] == "a9pid"
    assert A.select_run(runs, "fig4", horizon=12) is None
    # T: the longest run when None, the preset's when "preset", an exact value otherwise
    more = pd.concat([runs, pd.DataFrame([preset_row("fig9", "a9short", T=0.5, rms_error=9.0)])], ignore_index=True)
    assert A.select_run(more, "fig9")["run_id"] == "a9"
    assert A.select_run(more, "fig9", T=0.5)["run_id"] == "a9short"
    assert A.select_run(more, "fig9", T="preset")["run_id"] == "a9"
    only_short = more[more["run_id"] == "a9short"]
    assert A.select_run(only_short, "fig9", T="preset") is None


def test_run_config_round_trip():
    row = pd.Series(preset_row("fig7", "x", horizon=10, q0_offset=[0.01, 0.0]))
    cfg = A.run_config(row)
    assert cfg.horizon == 10 and cfg.optimizer.iterations == 100 and cfg.cost.B_u == 1e4
    assert cfg.q0_offset == [0.01, 0.0]
    assert flatten(cfg) == {**flatten(scenario_config("fig7", horizon=10, q0_offset=[0.01, 0.0]))}


# ------------------------------------------------------------------ claims

LEVERAGE_CLAIMS = ("fig9: a longer horizon reduces the delay, with the paper's iteration (transpose, 21 steps)",
                   "fig9: a longer horizon reduces the delay, with the converged optimum (shooting)",
                   "adaptive tracking of the optimised trajectory beats applying the optimised forces")


def test_claims_all_supported_on_a_supporting_table():
    v = verdicts(A.evaluate_claims(paper_runs()))
    assert len(v) == 13 + len(LEVERAGE_CLAIMS)
    # the leverage study's runs are not in this table: its claims say so, the paper's are all supported
    assert {v[c] for c in LEVERAGE_CLAIMS} == {A.NOT_MEASURABLE}
    assert {x for c, x in v.items() if c not in LEVERAGE_CLAIMS} == {A.SUPPORTED}, v


def leverage_runs(track_rms=0.5, direct_rms=1.0, long_delay=0.05, diverged=()):
    """A runs table of the leverage study: 5 ms / 975 ms horizons from the nominal's start (delay 0.3 s at
    5 ms), and every (scenario, N, horizon_dt) cell of shooting from the offset start in both modes."""
    rows = []
    for rule in ("transpose", "shooting"):
        rows.append(preset_row("fig9", f"s-{rule}", T=3.0, **{"optimizer.rule": rule}, delay_q1=0.3, delay_q2=0.3,
                               rms_error=1.3))
        rows.append(preset_row("fig9", f"l-{rule}", T=3.0, horizon=40, horizon_dt=0.025, delay_q1=long_delay,
                               delay_q2=long_delay, rms_error=0.9, **{"optimizer.rule": rule}))
    for s in ("fig9", "fig5"):
        for hdt in (0.0, 0.005, 0.01, 0.025):
            for N in (6, 10, 20, 40):
                for mode, rms in (("track", track_rms), ("direct", direct_rms)):
                    rid = f"{s}-{N}-{hdt}-{mode}"
                    rows.append(preset_row(s, rid, T=3.0, horizon=N, horizon_dt=hdt, q0_offset=[0.5, -0.5],
                                           status="diverged" if rid in diverged else "ok", rms_error=rms,
                                           **{"optimizer.rule": "shooting", "tracking.mode": mode}))
    return pd.DataFrame(rows)


def test_leverage_claims_follow_the_numbers():
    v = verdicts(A.evaluate_claims(leverage_runs()))
    assert [v[c] for c in LEVERAGE_CLAIMS] == [A.SUPPORTED] * 3
    v = verdicts(A.evaluate_claims(leverage_runs(track_rms=1.0, direct_rms=0.5, long_delay=0.29)))
    assert [v[c] for c in LEVERAGE_CLAIMS] == [A.CONTRADICTED] * 3
    # a diverged direct run loses to an adaptive one that is not: 32 cells, 17 of them won by diverging
    div = {f"fig9-{N}-{h}-direct" for N in (6, 10, 20, 40) for h in (0.0, 0.005, 0.01, 0.025)} | {"fig5-6-0.0-direct"}
    v = verdicts(A.evaluate_claims(leverage_runs(track_rms=1.0, direct_rms=0.5, diverged=div)))
    assert v[LEVERAGE_CLAIMS[2]] == A.SUPPORTED


def test_claims_follow_the_numbers():
    base = verdicts(A.evaluate_claims(paper_runs()))
    flips = {
        "adaptivity improves tracking under model error": {"a5": {"rms_error": 1.5}},
        "taming the cost (log) makes little difference": {"a4u": {"rms_error": 0.2}},
        "fig4: tracking the optimised trajectory accumulates a delay": {"a4": {"delay_q1": 0.0, "delay_q2": 0.001}},
        "fig9: the iteration lowers |grad Psi|": {"a9": {"grad_ratio_median": 2.2}},
        "fig7: the J^T J eigenvalues span a huge range": {"a7": {"eig_span_decades": 3.0}},
        "PID from the start diverges, PD then PID does not": {"a9pid": {"status": "ok", "t_end": 5.999}},
        "fig9: a longer horizon reduces the delay": {"a9h20": {"delay_q1": 0.03, "delay_q2": 0.03}},
        "fig4: a longer horizon reduces the tracking error": {"a4h20": {"rms_error": 0.2}},
    }
    for claim, change in flips.items():
        v = verdicts(A.evaluate_claims(paper_runs(**change)))
        assert base[claim] == A.SUPPORTED
        assert v[claim] == A.CONTRADICTED, (claim, v[claim])
        others = {k: x for k, x in v.items() if k != claim and x != base[k]}
        # the delay-based horizon claim also depends on the N=6 delay, nothing else should move
        assert not others or claim.startswith("fig4: tracking"), (claim, others)


def test_claims_not_measurable_when_runs_missing_or_failed():
    runs = paper_runs(a7={"status": "failed"})
    runs = runs[~runs["run_id"].isin(["a9pid", "a4h10", "a4h20"])]
    v = verdicts(A.evaluate_claims(runs))
    assert v["fig7: the iteration lowers |grad Psi|"] == A.NOT_MEASURABLE
    assert v["fig7: the J^T J eigenvalues span a huge range"] == A.NOT_MEASURABLE
    assert v["PID from the start diverges, PD then PID does not"] == A.NOT_MEASURABLE
    assert v["fig4: a longer horizon reduces the delay"] == A.NOT_MEASURABLE
    assert v["fig9: a longer horizon reduces the delay"] == A.SUPPORTED
    # no delay at N = 6: nothing to reduce
    v = verdicts(A.evaluate_claims(paper_runs(a9={"delay_q1": 0.0, "delay_q2": 0.0})))
    assert v["fig9: a longer horizon reduces the delay"] == A.NOT_MEASURABLE
    assert set(verdicts(A.evaluate_claims(pd.DataFrame(columns=["run_id", "status", "scenario"]))).values()) \
        == {A.NOT_MEASURABLE}


def test_claims_markdown_lists_every_claim():
    c = A.evaluate_claims(paper_runs(a5={"rms_error": 1.5}))
    md = A.claims_markdown(c)
    for claim in c["claim"]:
        assert f"## {claim}" in md
    assert "**contradicted**" in md and "a5, a5n" in md


# ------------------------------------------------------------------ figures

def _texts(fig):
    out = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        out += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()]
        leg = ax.get_legend()
        if leg is not None:
            out += [t.get_text() for t in leg.get_texts()]
    return out


@pytest.mark.parametrize("name", list(A.FIGURES))
def test_every_paper_figure_draws_with_units_and_footer(short_results, name):
    import matplotlib.pyplot as plt

    fr = A.from_results(short_results)
    ids = {s: f"id-{s}" for s in A.FIGURES[name][1]}
    fig = A.plot_figure(name, fr, ids)
    try:
        texts = _texts(fig)
        footer = [t for t in texts if t.startswith("fpirhc ")]
        assert footer and fpirhc.__version__ in footer[0]
        for rid in ids.values():
            assert rid in footer[0]
        joined = " ".join(texts)
        unit = {"fig2": "[m]", "fig3": "[m/s]", "fig4": "[m]", "fig5": "[m]", "fig6": "[N]", "fig7": "[N]",
                "fig8": "[m/s^2]", "fig9": "[m]", "fig10": "[N]"}[name]
        assert unit in joined
        assert "Time [s]" in joined or name == "fig3"
        if name in ("fig6", "fig7", "fig8", "fig9"):
            assert "Number of horizon" in joined
        legends = {"fig4": ("qN1", "qOpt1", "qRealEst1", "q1"), "fig5": ("qN2", "qRealEst2", "q2"),
                   "fig6": ("FOpt1", "FAd2", "Before iteration", "After iteration"),
                   "fig8": ("q''Est1", "q''Des1", "q''Def1", "q''1", "Eigval_1", "Eigval_24"),
                   "fig10": ("lambdaO1", "lambdaO2", "FOpt2", "FAd1")}.get(name, ())
        for lab in legends:
            assert lab in texts, (name, lab)
        # the plotted data are the stored columns
        if name == "fig2":
            line = fig.axes[0].get_lines()[0]
            np.testing.assert_array_equal(line.get_ydata(), short_results["id-free_decoupled"].steps["q1"].to_numpy())
    finally:
        plt.close(fig)


def test_gradient_panel_is_log_when_spanning_decades(short_results):
    import matplotlib.pyplot as plt

    fr = A.from_results(short_results)
    fig = A.plot_figure("fig9", fr, {"fig9": "id-fig9"})
    try:
        g = [ax for ax in fig.axes if "Gradient" in ax.get_title()][0]
        h = short_results["id-fig9"].horizons
        v = np.r_[h["grad_before"], h["grad_after"]]
        spans = np.log10(v.max() / v.min()) > 2
        assert (g.get_yscale() == "log") == spans
        assert ("log scale" in g.get_title()) == spans
    finally:
        plt.close(fig)


# ------------------------------------------------------------------ store-backed: load and the summary CLI

@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    """A store written through fpirhc.store's writer: three short fig9 runs and a free run."""
    store_mod = pytest.importorskip("fpirhc.runs.store")
    path = tmp_path_factory.mktemp("store")
    st = store_mod.Store(path)
    made = {}
    for over in ({"T": 0.05}, {"T": 0.05, "horizon": 10}, {"T": 0.05, "optimizer.iterations": 3}):
        cfg = scenario_config("fig9", **over)
        res = fpirhc.simulate_config(cfg)
        rid = store_mod.run_id(cfg)
        st.write(rid, store_mod.result_row(cfg, res, status=res.status.value), res.steps, res.horizons)
        made[rid] = res
    cfg = scenario_config("free_coupled", T=0.5)
    res = fpirhc.simulate_config(cfg)
    rid = store_mod.run_id(cfg)
    st.write(rid, store_mod.result_row(cfg, res, status="ok"), res.steps, res.horizons)
    made[rid] = res
    return path, made


def test_load_reads_store_into_frames(small_store):
    path, made = small_store
    fr = A.load(path)
    assert set(fr.runs["run_id"]) == set(made)
    for rid, res in made.items():
        s, h = fr.run(rid)
        assert len(s) == len(res.steps)
        np.testing.assert_allclose(s["q1"].to_numpy(), res.steps["q1"].to_numpy())
        assert len(h) == len(res.horizons)
    fr9 = A.load(path, scenario="fig9", horizons=False)
    assert len(fr9.runs) == 3 and fr9.horizons is None
    assert set(fr9.steps["run_id"]) == set(fr9.runs["run_id"])
    assert A.select_run(fr.runs, "fig9", T=0.05, horizon=10)["horizon"] == 10


def test_summary_cli_prints_grouped_table(small_store):
    path, made = small_store
    env = {**os.environ, "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path),
                          "--by", "horizon,optimizer.iterations", "--metrics", "rms_error", "--format", "csv",
                          "--pool", "all"],  # fig9 and free_coupled share a group: averaged only when asked
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    t = pd.read_csv(__import__("io").StringIO(out.stdout))
    assert list(t.columns) == ["horizon", "optimizer.iterations", "n_runs", "n_ok", "n_diverged", "n_failed",
                               "n_unreadable", "rms_error"]
    expect = {}
    for res in made.values():
        c = res.config
        expect.setdefault((c.horizon, c.optimizer.iterations), []).append(res.summary["rms_error"])
    assert len(t) == len(expect)
    for row in t.itertuples(index=False):
        assert row.rms_error == pytest.approx(np.mean(expect[(row.horizon, row[1])]), rel=1e-9)
    text = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path),
                           "--by", "scenario,horizon", "--where", "scenario=fig9"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert text.returncode == 0, text.stderr
    assert "fig9" in text.stdout and "free_coupled" not in text.stdout and "rms_error" in text.stdout
    bad = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(path), "--by", "nope"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and "nope" in bad.stderr


def test_select_run_reads_a_row_stored_before_a_later_key_as_its_default():
    """A store holding rows from before a key was added (the column is missing there) and rows after it."""
    from fpirhc.results.load import select_run
    from fpirhc.runs.config import flatten
    from fpirhc.runs.scenarios import scenario_config

    old = {k: v for k, v in flatten(scenario_config("fig9")).items() if not k.startswith("constraint.")}
    new = flatten(scenario_config("fig9", **{"constraint.velocity": "central"}))
    runs = pd.DataFrame([{**old, "run_id": "a", "status": "ok"}, {**new, "run_id": "b", "status": "ok"}])
    assert select_run(runs, "fig9")["run_id"] == "a"
    assert select_run(runs, "fig9", **{"constraint.velocity": "central"})["run_id"] == "b"
    assert select_run(runs, "fig9", **{"constraint.velocity": "backward"}) is None


# ------------------------------------------------------------------ each reviewed claim at its threshold (issue 23)
@pytest.mark.parametrize("claim, just_in, just_out", [
    # the signed delay: a known lag just above 5 ms on both DoFs; the same magnitude as a lead
    ("fig4: tracking the optimised trajectory accumulates a delay",
     {"a4": {"delay_q1": 0.0051, "delay_q2": 0.0051}}, {"a4": {"delay_q1": -0.0051, "delay_q2": -0.0051}}),
    ("fig4: tracking the optimised trajectory accumulates a delay",
     {"a4": {"delay_q1": 0.0051, "delay_q2": 0.0051}}, {"a4": {"delay_q1": 0.0049, "delay_q2": 0.0049}}),
    # a longer horizon: N = 20's signed delay within 0.9 x the N = 6 lag of zero, on either side
    ("fig9: a longer horizon reduces the delay",
     {"a9h20": {"delay_q1": -0.0179, "delay_q2": -0.0179}}, {"a9h20": {"delay_q1": -0.0181, "delay_q2": -0.0181}}),
    ("fig4: a longer horizon reduces the delay",
     {"a4h20": {"delay_q1": 0.0224, "delay_q2": 0.0224}}, {"a4h20": {"delay_q1": -0.0226, "delay_q2": -0.0226}}),
    # ratios and differences of rms errors, at their thresholds
    ("taming the cost (log) makes little difference", {"a4u": {"rms_error": 0.1110}}, {"a4u": {"rms_error": 0.1112}}),
    ("adaptivity improves tracking under model error", {"a5": {"rms_error": 0.899}}, {"a5": {"rms_error": 0.901}}),
    ("fig9: a longer horizon reduces the tracking error", {"a9h20": {"rms_error": 0.269}},
     {"a9h20": {"rms_error": 0.271}}),
    ("fig5: the iteration lowers |grad Psi|", {"a5": {"grad_ratio_median": 0.999}}, {"a5": {"grad_ratio_median": 1.0}}),
    ("fig9: the J^T J eigenvalues span a huge range", {"a9": {"eig_span_decades": 6.0}},
     {"a9": {"eig_span_decades": 5.99}}),
    ("PID from the start diverges, PD then PID does not", {}, {"a9": {"status": "diverged"}}),
])
def test_each_claim_flips_at_its_stated_threshold(claim, just_in, just_out):
    assert verdicts(A.evaluate_claims(paper_runs(**just_in)))[claim] == A.SUPPORTED
    assert verdicts(A.evaluate_claims(paper_runs(**just_out)))[claim] == A.CONTRADICTED


def test_claims_table_states_each_threshold():
    c = A.evaluate_claims(paper_runs()).set_index("claim")
    assert c.loc["fig4: tracking the optimised trajectory accumulates a delay", "threshold"] == \
        f"every DoF > 0 and mean > {A.DELAY_MIN_S} s"
    assert "positive = q lags" in c.loc["fig4: tracking the optimised trajectory accumulates a delay", "measure"]
    assert all(isinstance(t, str) and t for t in c["threshold"])

"""The paper's open choices as keys (issue 9): each option's documented effect against an independent
computation (the oracle's numpy horizon and Euler steps, sums of the recorded columns)."""
import numpy as np
import pytest

from oracle import horizon as OH
from oracle import plant as OP

import fpirhc
from fpirhc.method.kinematics import pid_gains
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.simulate import build
from fpirhc.runs.store import run_id


def _run(**kw):
    kw = {"T": 0.2, **kw}
    return fpirhc.simulate("fig9", **kw), build(scenario_config("fig9", **kw))


def _state(steps, k):
    return np.stack([steps[["q1", "q2"]].iloc[k].to_numpy(), steps[["d1q1", "d1q2"]].iloc[k].to_numpy()])


def test_defaults_keep_their_run_ids_and_new_values_change_them():
    base = run_id(scenario_config("fig9"))
    assert base == "6f76f26719ddf940"  # the id stored before these keys existed
    for key, value in (("chain", "estimated"), ("optimizer.warm_start", "shift"), ("tracking.integral_ref", "nominal"),
                       ("tracking.target", "predicted")):
        assert run_id(scenario_config("fig9", **{key: value})) != base, key


def test_shift_starts_each_horizon_from_the_previous_forces_and_multipliers_shifted():
    res, c = _run(**{"optimizer.warm_start": "shift", "optimizer.rule": "shooting", "optimizer.tol": 1e-6})
    K = 4
    h = 3  # horizon h starts from horizon h-1's F and lambda shifted by K steps (the last one repeated)
    F_prev = np.stack(res.horizons["F_opt"].iloc[h - 1]).reshape(2, K)
    lam_prev = np.stack(res.horizons["lambda_opt"].iloc[h - 1]).reshape(2, K)
    keep = np.minimum(np.arange(K) + K, K - 1)  # shifted by K: every entry is the last one
    z = _state(res.steps, h * K)
    qN = res.steps[["qN1", "qN2"]].to_numpy()
    _, Z, _ = fpirhc.method.plant.free_motion(c.exact, 1.0)
    ref = OH.Horizon(c.model, z, Z[h * K:h * K + 6, 0], 1e-3, c.costs)
    np.testing.assert_allclose(Z[h * K:h * K + K, 0], qN[h * K:h * K + K], rtol=0, atol=1e-12)
    x0 = ref.join(ref.nominal[2:].T, F_prev[:, keep], lam_prev[:, keep])
    assert res.horizons["grad_before"].iloc[h] == pytest.approx(float(np.linalg.norm(ref.grad(x0))), rel=1e-9)
    # and the default starts from F = lambda = 0, as the paper says
    res0, _ = _run(**{"optimizer.rule": "shooting", "optimizer.tol": 1e-6})
    x00 = ref.join(ref.nominal[2:].T, np.zeros((2, K)), np.zeros((2, K)))
    z0 = _state(res0.steps, h * K)
    ref0 = OH.Horizon(c.model, z0, Z[h * K:h * K + 6, 0], 1e-3, c.costs)
    assert res0.horizons["grad_before"].iloc[h] == pytest.approx(float(np.linalg.norm(ref0.grad(x00))), rel=1e-9)


def test_chain_optimized_starts_from_the_previous_qopt_points():
    # shooting converges, so qOpt is the model's Euler rollout under F_opt from the horizon's first points
    res, c = _run(chain="optimized", **{"optimizer.rule": "shooting"})
    K = 4
    q_opt = res.steps[["q_opt1", "q_opt2"]].to_numpy()
    for h in (1, 5):
        F = np.stack(res.horizons["F_opt"].iloc[h - 1]).reshape(2, K)
        p0, p1 = q_opt[(h - 1) * K], q_opt[(h - 1) * K + 1]  # the previous horizon's first two points
        z = np.stack([p0, (p1 - p0) / 1e-3])
        pts = [p0]
        for i in range(K + 1):
            z, _ = OP.euler_step(c.model, z, F[:, i] if i < K else np.zeros(2), 1e-3)
            pts.append(z[0])
        # its last two points (K, K+1) are this horizon's first two
        np.testing.assert_allclose(q_opt[h * K], pts[K], rtol=0, atol=1e-8)
        np.testing.assert_allclose(q_opt[h * K + 1], pts[K + 1], rtol=0, atol=1e-8)
    # with chain=plant the horizon starts at the plant's state instead
    res_p, _ = _run(**{"optimizer.rule": "shooting"})
    np.testing.assert_allclose(res_p.steps[["q_opt1", "q_opt2"]].to_numpy()[4], _state(res_p.steps, 4)[0], atol=1e-15)


def test_predicted_target_is_the_models_one_step_prediction_from_qopt():
    # the transpose rule leaves qOpt off the model's trajectory (c != 0), so the prediction differs from qOpt
    res, c = _run(T=0.05, **{"tracking.target": "predicted"})
    K = 4
    F = np.stack(res.horizons["F_opt"].iloc[0]).reshape(2, K)
    q_opt = res.steps[["q_opt1", "q_opt2"]].to_numpy()[:K]
    q_track = res.steps[["q_track1", "q_track2"]].to_numpy()[:K]
    np.testing.assert_array_equal(q_track[:2], q_opt[:2])  # the fixed points
    for i in range(K - 2):  # point i+2: the model's Euler step from the state the qOpt points i, i+1 give
        z = np.stack([q_opt[i], (q_opt[i + 1] - q_opt[i]) / 1e-3])
        z1, _ = OP.euler_step(c.model, z, F[:, i], 1e-3)  # (q(i+1), q'(i) + dt q''(i))
        np.testing.assert_allclose(q_track[i + 2], z1[0] + 1e-3 * z1[1], rtol=0, atol=1e-9)
    assert np.abs(q_track[2:] - q_opt[2:]).max() > 1e-6


@pytest.mark.parametrize("ref", ["track", "nominal"])
def test_pid_integral_reference(ref):
    # PID from the start: r_des = track'' + K_I e_int + K_P e + K_D e'; e_int is recovered from the recorded
    # columns and compared with the running sum of dt (reference - q)
    res, c = _run(T=0.1, **{"tracking.t_switch": 0.0, "tracking.integral_ref": ref})
    s = res.steps
    g = pid_gains(2, 6.0)
    e = s[["q_track1", "q_track2"]].to_numpy() - s[["q1", "q2"]].to_numpy()
    # e' from the tracked differences: q_track' is not recorded, but r_est = q_track'' and the state are; use
    # the forward difference of q_track over the horizon's grid (the tracker's own input)
    qt = s[["q_track1", "q_track2"]].to_numpy()
    dq = s[["d1q1", "d1q2"]].to_numpy()
    ed = np.vstack([(qt[1:] - qt[:-1]) / 1e-3, [np.nan, np.nan]]) - dq
    e_int = (s[["r_des1", "r_des2"]].to_numpy() - s[["r_est1", "r_est2"]].to_numpy() - g[1] * e - g[2] * ed) / g[0]
    refpos = s[["qN1", "qN2"]].to_numpy() if ref == "nominal" else qt
    want = np.vstack([[0.0, 0.0], np.cumsum(1e-3 * (refpos - s[["q1", "q2"]].to_numpy()), axis=0)[:-1]])
    K = 4  # the last step of each horizon has no forward difference inside the horizon: skip it
    rows = np.arange(len(s)) % K != K - 1
    np.testing.assert_allclose(e_int[rows], want[rows], rtol=1e-6, atol=1e-9)
    if ref == "nominal":  # the two readings differ once q_track and qN part
        other, _ = _run(T=0.1, **{"tracking.t_switch": 0.0})
        assert np.abs(other.steps["r_des1"].to_numpy() - s["r_des1"].to_numpy()).max() > 1e-9


@pytest.mark.parametrize("overrides, message", [
    ({"chain": "previous"}, "chain='previous' unknown; allowed: plant, estimated, optimized"),
    ({"optimizer.warm_start": "cold"}, "optimizer.warm_start='cold' unknown; allowed: none, shift"),
    ({"tracking.integral_ref": "qN"}, "tracking.integral_ref='qN' unknown; allowed: track, nominal"),
    ({"tracking.target": "future"}, "tracking.target='future' unknown; allowed: estimated, optimized, predicted"),
    ({"horizon_dt": 5e-3, "chain": "optimized"}, "chain=optimized need horizon_dt = dt"),
    ({"horizon_dt": 5e-3, "replan_every": 7, "optimizer.warm_start": "shift"}, "warm_start=shift needs replan_every"),
])
def test_unknown_readings_are_rejected_before_anything_runs(overrides, message):
    with pytest.raises(fpirhc.ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        scenario_config("fig9", **overrides)


def _fig9_horizon(k=700, offset=0.3):
    from fpirhc.method.horizon import HorizonProblem
    from fpirhc.method.plant import free_motion

    c = build(scenario_config("fig9"))
    _, Z, _ = free_motion(c.exact, 1.0)
    z0 = Z[k].copy()
    z0[0] += offset
    return HorizonProblem(c.model, z0, Z[k:k + 6, 0], 1e-3, c.costs), c


def _one_step(hp, **settings):
    from fpirhc.method.optimizer import HorizonOptimizer, OptimizerSettings

    return HorizonOptimizer(OptimizerSettings(iterations=1, record_eigenvalues=False, **settings)).solve(hp)


@pytest.mark.parametrize("block", ["all", "qFl", "dof", "element"])
def test_each_block_step_is_bounded_by_the_deformation(block):
    from fpirhc.method.deformation import Deformation

    hp, _ = _fig9_horizon()
    d = Deformation("tanh", 1e-3, 0.3)
    bound = d.F(1e12) - d.x_star  # F(inf) - x* = atanh(1/2) - x* = 0.29
    x0 = hp.initial_guess()
    step = _one_step(hp, block=block).x - x0
    D, K = hp.D, hp.K
    m = np.arange(hp.nx)
    ids = {"all": 0 * m, "qFl": m // (D * K), "dof": m // K, "element": m}[block]
    norms = np.array([np.linalg.norm(step[ids == b]) for b in np.unique(ids)])
    # a block of large |h| takes the whole bound, F(inf) - x*, to round-off
    assert norms.max() <= bound * (1 + 1e-12) and norms.max() > 0.5 * bound
    F_move = np.abs(hp.split(step)[1]).max()
    if block == "all":
        assert F_move < 1e-3  # the whole-vector step is spent on q and lambda: F barely moves
    else:
        assert F_move > 1e-2  # its own bound: the F block moves


def test_gradient_rule_is_the_bounded_step_along_grad_psi():
    from fpirhc.method.deformation import Deformation

    hp, c = _fig9_horizon()
    ref = OH.Horizon(hp.plant, hp.z0, hp.nominal, hp.dt, hp.costs)
    x0 = hp.initial_guess()
    g = ref.grad(x0)
    want = x0 - (Deformation("tanh", 1e-3, 0.3).F(Deformation("tanh", 1e-3, 0.3).x_star + 1e-3 * np.linalg.norm(g))
                 - Deformation("tanh", 1e-3, 0.3).x_star) / (np.linalg.norm(g) + 1e-10) * g
    np.testing.assert_allclose(_one_step(hp, rule="gradient").x, want, rtol=1e-12, atol=1e-12)


def test_newton_bounded_takes_a_bounded_step_along_the_newton_direction():
    from fpirhc.method.deformation import Deformation

    hp, _ = _fig9_horizon()
    x0 = hp.initial_guess()
    J, _ = hp.jacobian(x0, 1e-10, mode="auto")
    h = np.linalg.lstsq(J, hp.grad(x0), rcond=None)[0]
    d = Deformation("tanh", 1e-3, 0.3)
    nh = np.linalg.norm(h)
    want = x0 - (d.F(d.x_star + 1e-3 * nh) - d.x_star) / (nh + 1e-10) * h
    got = _one_step(hp, rule="newton_bounded").x
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9 * np.abs(want).max())
    assert np.linalg.norm(got - x0) <= (d.F(1e12) - d.x_star) * (1 + 1e-12)


def test_undamped_newton_stops_instead_of_growing_to_1e48():
    # the bench's captured fig9 horizons: after the Jacobian is re-estimated at step 10, |grad Psi| used to
    # grow to ~1e48 by step 21 without overflowing; it now stops as non-finite and returns the last iterate
    from fpirhc.bench.harness import capture_problems
    from fpirhc.method.optimizer import HorizonOptimizer, HorizonStatus, OptimizerSettings
    from fpirhc.method._solver_kernels import NEWTON_GROWTH_STOP

    probs = capture_problems(6, 3, 1.0)
    probs = probs[0] if isinstance(probs, tuple) else probs
    stopped = 0
    for hp in probs:
        sol = HorizonOptimizer(OptimizerSettings(rule="newton", iterations=21)).solve(hp)
        assert sol.grad_after <= NEWTON_GROWTH_STOP * sol.grad_before
        stopped += sol.status is HorizonStatus.NONFINITE
    assert stopped >= 1


# ---- the whole space of readings (issue 23): constructed runs, known answers -----------------------------
import itertools  # noqa: E402
from pathlib import Path  # noqa: E402

import pandas as pd  # noqa: E402
import yaml  # noqa: E402

from fpirhc.results import readings as R  # noqa: E402
from fpirhc.results import readings_extra as X  # noqa: E402
from fpirhc.results import readings_space as S  # noqa: E402
from fpirhc.results.claims import evaluate_claims  # noqa: E402
from fpirhc.runs.config import flatten  # noqa: E402
from fpirhc.runs.scenarios import SCENARIOS  # noqa: E402

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"


def test_the_full_sweeps_are_the_product_of_the_space():
    full = yaml.safe_load((SWEEPS / "readings_full.yaml").read_text())["params"]
    half = yaml.safe_load((SWEEPS / "readings_full_target.yaml").read_text())["params"]
    for k, vals in R.SPACE.items():
        if k == "tracking.target":
            assert k not in full and half[k] == "predicted" and set(vals) == {R.TARGET_OWN, "predicted"}
        else:
            assert tuple(full[k]) == vals and tuple(half[k]) == vals, k
    assert tuple(full["scenario"]) == R.READING_SCENARIOS and "fig4" not in half["scenario"]
    assert full["T"] == half["T"] == R.READINGS_T
    assert R.SPACE_SIZE == 2592


def _run_row(scenario, rid, **values):
    row = {**flatten(SCENARIOS[scenario]), "T": 2.0, "run_id": rid, "status": "ok", **values}
    return row


def test_reading_runs_keep_fig4s_own_target_for_every_target_reading():
    rows = [_run_row("fig4", "a4"), _run_row("fig9", "a9"),
            _run_row("fig9", "p9", **{"tracking.target": "predicted"}),
            _run_row("fig4", "p4", **{"tracking.target": "predicted"})]  # fig4 tracks qOpt: not a reading
    sel = R.reading_runs(pd.DataFrame(rows))
    got = sorted(zip(sel["run_id"], sel["tracking.target"]))
    assert got == sorted([("a4", R.TARGET_OWN), ("a4", "predicted"), ("a9", R.TARGET_OWN), ("p9", "predicted")])


def _table(effect):
    """A balanced constructed readings table over three keys, fidelity = the sum of known effects."""
    rows = []
    for a, b, c in itertools.product(("x", "y"), ("p", "q", "r"), ("u", "v")):
        f = effect[a] + effect[b] + (0.2 if (a, c) == ("y", "v") else 0.0)  # one interaction: a x c
        rows.append({"reading": f"{a}{b}{c}", "ka": a, "kb": b, "kc": c, "fidelity": f,
                     "base_supported": int(b == "r") + int(a == "x"), "base_measured": 2})
    return pd.DataFrame(rows)


def test_main_effects_and_interactions_recover_known_effects():
    t = _table({"x": 0.0, "y": 0.3, "p": 0.0, "q": 0.1, "r": 0.5})
    e = S.main_effects(t, ["ka", "kb", "kc"]).set_index(["key", "value"])
    # ka: y - x = 0.3 plus half of the 0.2 interaction (it acts on half of y's cells)
    assert e.loc[("ka", "y"), "mean_fidelity"] - e.loc[("ka", "x"), "mean_fidelity"] == pytest.approx(0.4)
    assert e.loc[("kb", "r"), "mean_fidelity"] - e.loc[("kb", "p"), "mean_fidelity"] == pytest.approx(0.5)
    assert e.loc[("kb", "r"), "mean_claims"] == pytest.approx(1.5) and e.loc[("kb", "p"), "max_claims"] == 1
    assert e.loc[("kb", "p"), "key_spread"] == pytest.approx(0.5)
    inter = S.interactions(t, ["ka", "kb", "kc"])
    top = inter.iloc[0]
    assert {top["key_a"], top["key_b"]} == {"ka", "kc"} and top["interaction"] == pytest.approx(0.05)
    assert inter.set_index(["key_a", "key_b"]).loc[("ka", "kb"), "interaction"] == pytest.approx(0.0, abs=1e-12)


def test_pareto_front_keeps_only_undominated_readings():
    t = pd.DataFrame({"reading": list("abcde"), "fidelity": [0.9, 0.8, 0.95, 0.5, 0.95],
                      "base_supported": [3, 5, 2, 6, 1], "base_measured": 7})
    assert list(S.pareto_front(t)["reading"]) == ["d", "b", "a", "c"]  # e: c has the same fidelity, more claims
    r = S.reproduces(t)
    assert r["best_fidelity"] == 0.95 and r["most_claims"] == 6 and r["both"] == [] and r["n_all_inside"] == 0
    t2 = t.assign(fidelity=[1.0, 1.0, 0.2, 0.1, 0.1], base_supported=[7, 6, 7, 1, 1])
    assert S.reproduces(t2)["both"] == ["a"]


def test_extra_sweeps_make_every_claims_runs_or_say_why_not():
    base = {k: v[0] for k, v in R.SPACE.items()}
    calls, skipped = X.extra_sweeps(base)
    flat = [" ".join(c) for c in calls]
    assert flat[0].startswith("scenario=fig4,fig4_untamed,fig9 ") and "+horizon=6,10,20 tracking.t_switch=0,1" in flat[0]
    assert X.extra_sweeps(base, leverage=False) == (calls[:1], [])
    lev = [c for c in flat if "T=3" in c]
    assert len(lev) == 6 and not skipped
    assert all("horizon_dt=0.001,0.005,0.01,0.025" in c for c in lev)
    # chain=optimized cannot make the coarse grids: they are left out and named; shooting off forward needs fd
    calls, skipped = X.extra_sweeps({**base, "chain": "optimized", "constraint.velocity": "central"})
    lev = [" ".join(c) for c in calls if "T=3" in c]
    assert lev and all("horizon_dt=0.001 " in c + " " for c in lev) and len(skipped) == 6 * 3
    assert all("optimizer.hessian=fd" in c for c in lev if "optimizer.rule=shooting" in c)
    # predicted: fig4 keeps qOpt, fig9 tracks the prediction
    calls, _ = X.extra_sweeps({**base, "tracking.target": "predicted"})
    f4 = [" ".join(c) for c in calls if c[0] == "scenario=fig4,fig4_untamed"][0]
    f9 = [" ".join(c) for c in calls if c[0] == "scenario=fig9" and "T=2" in c][0]
    assert "tracking.target" not in f4 and "tracking.target=predicted" in f9


def test_claims_view_selects_a_readings_runs_as_the_presets():
    # a reading's runs (rule newton_bounded, block qFl) and its extras, as the claims see them
    ov = {"optimizer.rule": "newton_bounded", "optimizer.block": "qFl"}
    rows = [_run_row("fig4", "r4", delay_q1=0.02, delay_q2=0.01, rms_error=0.1, **ov),
            _run_row("fig4_untamed", "r4u", rms_error=0.5, **ov),
            _run_row("fig9", "r9", rms_error=0.3, **ov),
            _run_row("fig9", "r9pid", status="diverged", **{**ov, "tracking.t_switch": 0.0}),
            _run_row("fig9", "s9", T=3.0, **{**ov, "optimizer.rule": "shooting", "q0_offset": [0.0, 0.0]})]
    runs = pd.DataFrame(rows)
    values = {"optimizer.rule": "newton_bounded", "optimizer.block": "qFl"}
    assert set(X.extra_rows(runs, values)["run_id"]) == {"r4", "r4u", "r9", "r9pid", "s9"}
    assert not len(X.extra_rows(runs, {**values, "optimizer.block": "all"}))
    c = evaluate_claims(R.claims_view(runs), 2.0).set_index("claim")
    assert c.loc["fig4: tracking the optimised trajectory accumulates a delay", "runs"] == "r4"
    assert c.loc["taming the cost (log) makes little difference", "verdict"] == "contradicted"
    assert c.loc["PID from the start diverges, PD then PID does not", "verdict"] == "supported"
    view = R.claims_view(runs)
    assert list(view["optimizer.rule"]) == ["transpose"] * 4 + ["shooting"]
    # the raw rows are not the presets' (their keys differ), so the claims would not see them
    raw = evaluate_claims(runs, 2.0)
    assert set(raw["verdict"]) == {"not measurable"}


def test_simulated_extras_are_the_claims_runs_of_the_reading():
    values = {"optimizer.rule": "newton_bounded", "optimizer.block": "qFl", "tracking.target": "predicted"}
    d = X.simulate_extras(values)
    assert len(d) == 10 and set(d["scenario"]) == {"fig4", "fig4_untamed", "fig9"}
    assert set(X.extra_rows(d, values)["run_id"]) == set(d["run_id"])
    # fig4 keeps qOpt, fig9 tracks the prediction; every row is the reading's
    assert set(d.loc[d["scenario"] == "fig9", "tracking.target"]) == {"predicted"}
    assert set(d.loc[d["scenario"] != "fig9", "tracking.target"]) == {"optimized"}
    assert set(d["optimizer.rule"]) == {"newton_bounded"} and len(set(d["run_id"])) == 10

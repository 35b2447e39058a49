"""A coarser horizon grid (horizon_dt), replanning (replan_every) and classical RHC (tracking.mode=direct),
each against an independent computation: the model's own Euler steps (tests/oracle), the recorded forces."""
import subprocess
import sys

import numpy as np
import pytest

from oracle import plant as OP

import fpirhc
from fpirhc.runs.simulate import build
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.store import run_id


def _run(**kw):
    kw = {"T": 0.3, "horizon": 6, **kw}
    return fpirhc.simulate("fig9", **kw), build(scenario_config("fig9", **kw))


def test_default_grid_is_the_plant_grid_and_keeps_run_ids():
    a, _ = _run()
    b, _ = _run(horizon_dt=1e-3, replan_every=4)  # the same reading, spelled out: the same config and id
    assert run_id(scenario_config("fig9", horizon_dt=1e-3, replan_every=4)) == run_id(scenario_config("fig9"))
    for col in a.steps.columns:
        np.testing.assert_array_equal(a.steps[col].to_numpy(), b.steps[col].to_numpy(), err_msg=col)
    # run ids of configs that do not set the new keys are those stored before the keys existed
    assert run_id(scenario_config("fig9")) == "6f76f26719ddf940"
    assert run_id(scenario_config("fig4")) == "b1c6a5572669cade"
    assert run_id(scenario_config("fig9", horizon_dt=5e-3)) != run_id(scenario_config("fig9"))
    assert run_id(scenario_config("fig9", **{"tracking.mode": "direct"})) != run_id(scenario_config("fig9"))


def test_coarse_constraints_hold_on_the_models_euler_trajectory_at_horizon_dt():
    # shooting converges, so qOpt is feasible: the model's Euler trajectory at horizon_dt under F_opt
    hdt, N = 5e-3, 8
    res, c = _run(horizon=N, horizon_dt=hdt, **{"optimizer.rule": "shooting"})
    r, K = 5, N - 2
    F = np.stack(res.horizons["F_opt"].iloc[0]).reshape(2, K)
    z = np.stack([res.steps[["q1", "q2"]].iloc[0].to_numpy(), res.steps[["d1q1", "d1q2"]].iloc[0].to_numpy()])
    qs = [z[0].copy()]
    for i in range(N - 1):
        z, _ = OP.euler_step(c.model, z, F[:, i] if i < K else np.zeros(2), hdt)
        qs.append(z[0].copy())
    q_opt = res.steps[["q_opt1", "q_opt2"]].to_numpy()[:K * r]
    on_grid = np.arange(K * r) % r == 0
    assert np.isnan(q_opt[~on_grid]).all()  # qOpt exists at the horizon's grid points only
    np.testing.assert_allclose(q_opt[on_grid], np.array(qs)[:K], rtol=0, atol=1e-9)


def test_zero_order_hold_rollout_equals_a_direct_euler_integration_at_dt():
    hdt, N, r = 10e-3, 6, 10
    res, c = _run(horizon=N, horizon_dt=hdt)
    K = N - 2
    F = np.stack(res.horizons["F_opt"].iloc[1]).reshape(2, K)
    k0 = K * r  # horizon 1 starts after the span of horizon 0
    z = np.stack([res.steps[["q1", "q2"]].iloc[k0].to_numpy(), res.steps[["d1q1", "d1q2"]].iloc[k0].to_numpy()])
    qs = []
    for s in range(K * r):
        qs.append(z[0].copy())
        z, _ = OP.euler_step(c.model, z, F[:, s // r], 1e-3)
    q_est = res.steps[["q_est1", "q_est2"]].to_numpy()[k0:k0 + K * r]
    np.testing.assert_allclose(q_est, np.array(qs), rtol=0, atol=1e-12)


@pytest.mark.parametrize("hdt", [0.0, 5e-3])
def test_direct_mode_applies_exactly_the_optimal_forces(hdt):
    res, c = _run(horizon=8, horizon_dt=hdt, q0_offset=[0.5, -0.5],
                  **{"tracking.mode": "direct", "optimizer.rule": "shooting"})
    assert res.status.value == "ok"
    F = res.steps[["F1", "F2"]].to_numpy()
    np.testing.assert_array_equal(F, res.steps[["F_opt1", "F_opt2"]].to_numpy())
    assert np.abs(F).max() > 1.0  # from an offset start the optimum pushes: the comparison is not of zeros
    assert res.steps[["r_des1", "r_def2"]].isna().all().all()  # no tracking controller ran
    # the plant is the exact model integrated by Euler under those forces
    z = np.stack([res.steps[["q1", "q2"]].iloc[0].to_numpy(), res.steps[["d1q1", "d1q2"]].iloc[0].to_numpy()])
    for s in range(len(F) - 1):
        z, _ = OP.euler_step(c.exact, z, F[s], 1e-3)
    np.testing.assert_allclose(z[0], res.steps[["q1", "q2"]].iloc[-1].to_numpy(), rtol=0, atol=1e-9)


@pytest.mark.parametrize("hdt, replan", [(0.0, 1), (0.0, 3), (5e-3, 7), (5e-3, 20)])
def test_a_horizon_starts_every_replan_every_steps(hdt, replan):
    res, _ = _run(horizon=6, horizon_dt=hdt, replan_every=replan, T=0.2)
    n_h = -(-200 // replan)  # every step of T is simulated: a last horizon of 200 mod replan steps (3: 2, 7: 4)
    assert len(res.horizons) == n_h and len(res.steps) == 200
    np.testing.assert_allclose(res.horizons["t"].to_numpy(), np.arange(n_h) * replan * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.steps["horizon"].to_numpy(), np.arange(200) // replan)


@pytest.mark.parametrize("overrides, message", [
    ({"horizon_dt": 2.5e-3}, "horizon_dt=0.0025 must be a whole multiple of dt=0.001"),
    ({"horizon_dt": -1e-3}, "horizon_dt=-0.001 must be >= 0"),
    ({"replan_every": 5}, "replan_every=5 outside 1..4"),
    ({"replan_every": -1}, "replan_every=-1 outside 1..4"),
    ({"horizon_dt": 5e-3, "replan_every": 21}, "replan_every=21 outside 1..20"),
    ({"horizon_dt": 5e-3, "tracking.target": "optimized"}, "tracking.target=optimized needs horizon_dt = dt"),
    ({"tracking.mode": "direct", "tracking.target": "nominal"}, "tracking.mode=direct applies the optimised"),
    ({"tracking.mode": "open"}, "tracking.mode='open' unknown; allowed: track, direct"),
])
def test_bad_grid_values_are_rejected_before_anything_runs(overrides, message):
    with pytest.raises(fpirhc.ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        scenario_config("fig9", **overrides)


@pytest.mark.slow
def test_sweep_rejects_a_bad_horizon_dt_with_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "fpirhc.sweep", "+horizon=6", "horizon_dt=0.0025", f"store={tmp_path}/s"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "horizon_dt=0.0025 must be a whole multiple of dt" in lines[0]
    assert not (tmp_path / "s").exists()

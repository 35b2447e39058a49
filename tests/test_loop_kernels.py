"""The compiled closed loop (fpirhc/method/_loop_kernels.py) against the per-horizon Python loop it replaced.

The reference (tests/reference_loop.py) calls the package's public objects horizon by horizon; the compiled loop
must record the same numbers bit for bit in every option that changes its path: the step rules and shooting,
both Jacobians, warm start, a coarse grid, replanning, chaining, every tracking target, direct mode, the
constraint readings, a divergence, a first-order and a third-order plant, and IPOPT (solved in Python between the
compiled steps).
"""
import numpy as np
import pytest

from fpirhc.method import _ipopt
from fpirhc.method.closed_loop import ClosedLoop
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.optimizer import OptimizerSettings
from fpirhc.method.plant import ThirdOrderOscillator, free_motion
from fpirhc.method.tracking import TrackingSettings
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.simulate import build

from reference_loop import run_reference

CASES = {
    "fig9": {},
    "shooting": {"optimizer.rule": "shooting"},
    "exact_J": {"optimizer.jacobian": "exact"},
    "coloured_lm": {"optimizer.rule": "lm", "optimizer.jacobian": "coloured"},
    "newton_bounded_dof": {"optimizer.rule": "newton_bounded", "optimizer.block": "dof"},
    "gradient": {"optimizer.rule": "gradient"},
    "warm": {"optimizer.warm_start": "shift"},
    "coarse": {"horizon_dt": 0.002, "horizon": 8},
    "replan": {"replan_every": 2},
    "chain_estimated": {"chain": "estimated"},
    "chain_optimized": {"chain": "optimized"},
    "target_optimized": {"tracking.target": "optimized"},
    "target_predicted": {"tracking.target": "predicted"},
    "target_nominal": {"tracking.target": "nominal"},
    "integral_nominal": {"tracking.integral_ref": "nominal"},
    "direct_coarse": {"tracking.mode": "direct", "tracking.target": "estimated", "horizon_dt": 0.002,
                      "optimizer.rule": "shooting"},
    "central_force": {"constraint.velocity": "central", "constraint.scale": "force"},
    "backward_position_shooting": {"constraint.velocity": "backward", "constraint.scale": "position",
                                   "optimizer.rule": "shooting", "optimizer.hessian": "fd"},
    "no_eigenvalues": {"optimizer.record_eigenvalues": False},
}


def _compare(loop, T, Znom, z0):
    res = loop.run(T, Znom, z0)
    ref, hrows, diverged = run_reference(loop, T, Znom, z0)
    st, D, n = res.steps, loop.model.dof, loop.model.order
    assert len(st) == len(ref["Z"]) and (res.status.value == "diverged") == diverged
    for m in range(n):
        for j in range(D):
            np.testing.assert_array_equal(st[f"q{j + 1}" if m == 0 else f"d{m}q{j + 1}"], ref["Z"][:, m, j])
    for key, arr in ref.items():
        for j in range(D):
            if key != "Z":
                np.testing.assert_array_equal(st[f"{key}{j + 1}"], arr[:, j], err_msg=key)
    hz = res.horizons
    assert len(hz) == len(hrows)
    for col in ("grad_before", "grad_after", "iterations", "residual_norm", "cost", "opt_status", "grad_evals"):
        np.testing.assert_array_equal(hz[col].to_numpy(), np.array([row[col] for row in hrows]), err_msg=col)
    for col in ("F_opt", "lambda_opt", "eigenvalues"):
        for got, want in zip(hz[col], hrows):
            np.testing.assert_array_equal(got, want[col], err_msg=col)
    return res


def _loop_for(cfg):
    c = build(cfg)
    loop = ClosedLoop(c.exact, c.model, c.costs, c.optimizer, c.tracking, cfg.horizon, cfg.dt, cfg.bound,
                      horizon_dt=cfg.horizon_dt, replan_every=cfg.replan_every, chain=cfg.chain,
                      constraint=cfg.constraint)
    _, Znom, _ = free_motion(c.exact, (loop.nominal_steps(cfg.T) + 1) * cfg.dt, cfg.dt)
    z0 = Znom[0].copy()
    z0[0] += np.asarray(cfg.q0_offset[:c.exact.dof], float)
    z0[1] += np.asarray(cfg.qd0_offset[:c.exact.dof], float)
    return loop, Znom, z0


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_loop_equals_python_loop(case):
    cfg = scenario_config("fig9", T=0.24, **CASES[case])
    loop, Znom, z0 = _loop_for(cfg)
    res = _compare(loop, cfg.T, Znom, z0)
    assert len(res.horizons) == (int(round(cfg.T / cfg.dt)) // loop.replan_every) or res.status.value == "diverged"
    if case == "target_nominal":
        assert set(res.horizons["opt_status"]) == {"skipped"}


@pytest.mark.parametrize("case", ["shooting", "coarse", "direct_coarse", "chain_estimated", "warm"])
def test_a_last_horizon_cut_to_fit_T_equals_the_python_loop(case):
    """T = 0.243 s is not whole horizons (4, 12 or 8 plant steps): both loops simulate its 243 steps, the last
    horizon planned whole and applied for the 3 (or 3 of 12, 3 of 8) steps left, mid-way through a force held
    for 2 plant steps on the coarse grids."""
    cfg = scenario_config("fig9", T=0.243, **CASES[case])
    loop, Znom, z0 = _loop_for(cfg)
    res = _compare(loop, cfg.T, Znom, z0)
    assert len(res.steps) == 243 and len(res.horizons) == -(-243 // loop.replan_every)


def test_divergence_stops_both_at_the_same_step():
    """fig9 with the paper's printed '+' sign in the tracker diverges; both loops stop at the same step."""
    cfg = scenario_config("fig9", T=1.0, **{"tracking.sign": 1.0})
    loop, Znom, z0 = _loop_for(cfg)
    res = _compare(loop, cfg.T, Znom, z0)
    assert res.status.value == "diverged" and len(res.steps) < 1000
    assert f"horizon {len(res.horizons) - 1})" in res.message


def test_third_order_plant_and_progress_in_chunks():
    plant = ThirdOrderOscillator()
    costs = HorizonCosts.from_params(1e-1, 6, 2e-1, 8, 1.0, 6, 1e1, 0.1)
    loop = ClosedLoop(plant, plant, costs, OptimizerSettings(rule="shooting", iterations=20), TrackingSettings(),
                      horizon=7, dt=1e-3)
    T = 0.2
    _, Znom, _ = free_motion(plant, (loop.nominal_steps(T) + 1) * 1e-3, 1e-3)
    z0 = Znom[0].copy()
    z0[0] += 0.01
    _compare(loop, T, Znom, z0)
    calls = []
    res = loop.run(T, Znom, z0, progress=lambda done, total: calls.append((done, total)))
    n_h = len(res.horizons)
    assert calls[-1] == (n_h, n_h) and [c[0] for c in calls] == sorted(c[0] for c in calls) and len(calls) > 1


@pytest.mark.skipif(not _ipopt.available(), reason="casadi not installed")
def test_ipopt_between_compiled_steps():
    cfg = scenario_config("fig9", T=0.04, **{"optimizer.rule": "ipopt"})
    loop, Znom, z0 = _loop_for(cfg)
    res = _compare(loop, cfg.T, Znom, z0)
    assert set(res.horizons["opt_status"]) == {"done"}

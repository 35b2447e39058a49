"""Closed loop: horizon chaining, records, divergence as a status, generality in D and n, the presets."""
import numpy as np
import pytest

import fpirhc
from fpirhc.method.closed_loop import ClosedLoop
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.optimizer import OptimizerSettings
from fpirhc.method.plant import ThirdOrderOscillator, VanDerPolChain, VanDerPolParams, approximate_params, free_motion
from fpirhc.method.result import Status, tracking_delay
from fpirhc.runs.scenarios import SCENARIOS
from fpirhc.method.tracking import TrackingSettings


def test_horizons_chain_by_K_steps():
    r = fpirhc.simulate("fig9", T=0.1, horizon=6)
    K = 4
    assert r.status is Status.OK
    assert len(r.horizons) == 100 // K and len(r.steps) == 100
    np.testing.assert_allclose(r.horizons.t.diff().dropna(), K * 1e-3)
    assert (r.steps.groupby("horizon").size() == K).all()
    # the tracked trajectory's first point is the plant's own state at each horizon start
    first = r.steps.groupby("horizon").head(1)
    np.testing.assert_allclose(first.q_track1, first.q1, atol=1e-12)
    assert r.horizons.eigenvalues.iloc[0].shape == (24,)
    assert r.horizons.F_opt.iloc[0].shape == (8,)


def test_fig9_records_and_summary_keys():
    r = fpirhc.simulate("fig9", T=0.2)
    for col in ("t", "q1", "d1q1", "r1", "r_des1", "r_def1", "r_est1", "qN1", "q_track1", "q_opt1", "q_est1",
                "F1", "F_opt2", "lam2"):
        assert col in r.steps.columns and r.steps[col].notna().all(), col
    for key in ("rms_error_q1", "max_error_q2", "delay_q1", "grad_before_median", "grad_after_median",
                "eig_min", "eig_max", "max_abs_F", "wall_time", "status"):
        assert key in r.summary
    e = r.steps.q1 - r.steps.qN1
    assert r.summary["rms_error_q1"] == pytest.approx(float(np.sqrt((e ** 2).mean())))
    assert r.summary["eig_max"] > 1e12


def test_divergence_is_a_status_and_keeps_the_record():
    # non-adaptive tracking under Table 1 model error from 0.3 m off leaves the bound (measured ~0.14 s)
    r = fpirhc.simulate("fig9", T=2.0, q0_offset=[0.3, -0.3],
                        **{"tracking.target": "nominal", "tracking.adaptive": False})
    assert r.status is Status.DIVERGED and not r.success
    assert "bound" in r.message
    assert 0 < len(r.steps) < 2000
    assert np.isfinite(r.steps[["q1", "q2"]].to_numpy()).all()
    assert r.summary["status"] == "diverged"


def test_tracking_delay_recovers_a_shift():
    t = np.arange(0, 6, 1e-3)
    ref = np.sin(2 * np.pi * 0.4 * t) + 0.3 * np.sin(2 * np.pi * 1.1 * t)
    lagged = np.interp(t - 0.137, t, ref)
    assert tracking_delay(ref, lagged, 1e-3) == pytest.approx(0.137, abs=2e-3)
    assert tracking_delay(ref, ref, 1e-3) == 0.0


def test_third_order_and_three_oscillator_plants_run_unchanged():
    costs = HorizonCosts.from_params(1e-2, 6, 1e-2, 6, 1.0, 6, 0.0, 0.1)
    chain = VanDerPolParams(m=(1, 2, 1.5), k=(10, 15, 12), L0=(-5, 3, 11), b=(1.2, 1.3, 1.1), a=(.4, .5, .3))
    cases = [(VanDerPolChain(chain), VanDerPolChain(approximate_params(chain, {"m": 1.1}))),
             (ThirdOrderOscillator(), ThirdOrderOscillator(m=1.2, c=2.5))]
    for exact, model in cases:
        N = 7
        _, Z, _ = free_motion(exact, T=0.6, dt=1e-3, z0=np.full((exact.order, exact.dof), 0.1))
        loop = ClosedLoop(exact, model, costs, OptimizerSettings(rule="lm", iterations=3),
                          TrackingSettings(adaptive=True), horizon=N, dt=1e-3)
        r = loop.run(0.5, Z, Z[0])
        assert r.status is Status.OK
        assert len(r.horizons) == 500 // (N - exact.order)
        assert r.horizons.eigenvalues.iloc[0].shape == (3 * exact.dof * (N - exact.order),)
        # the adaptive controller makes the plant follow what it is asked to track, despite the model error
        err = np.abs(r.steps[[f"q{j}" for j in range(1, exact.dof + 1)]].to_numpy()
                     - r.steps[[f"q_track{j}" for j in range(1, exact.dof + 1)]].to_numpy())
        assert err.max() < 1e-3, err.max()


def test_overrides_and_bad_input():
    cfg = fpirhc.scenario_config("fig9", horizon=10, optimizer={"iterations": 5}, **{"cost.alpha_c": 6})
    assert cfg.horizon == 10 and cfg.optimizer.iterations == 5 and cfg.cost.alpha_c == 6.0
    assert SCENARIOS["fig9"].horizon == 6, "presets are never mutated"
    bad = [({"horizon": 3}, "horizon"), ({"dt": -1e-3}, "dt"), ({"T": 0}, "T"),
           ({"plant.name": "pendulum"}, "plant.name"), ({"optimizer.iteratons": 3}, "did you mean 'optimizer.iterations'"),
           ({"optimizer.iterations": "many"}, "optimizer.iterations must be an integer"),
           ({"tracking.target": "qopt"}, "allowed: estimated, optimized, predicted, nominal")]
    for overrides, text in bad:
        with pytest.raises(fpirhc.ConfigError, match=text.replace("(", r"\(")):
            fpirhc.simulate("fig9", **{"T": 0.1, **overrides})
    with pytest.raises(fpirhc.ConfigError, match="scenario='fig11' unknown"):
        fpirhc.simulate("fig11")


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_every_paper_preset_runs_to_the_end_or_a_recorded_divergence(scenario):
    r = fpirhc.simulate(scenario)
    assert r.status in (Status.OK, Status.DIVERGED)
    if r.status is Status.OK:
        assert r.summary["t_end"] == pytest.approx(SCENARIOS[scenario].T - (0 if scenario.startswith("free") else 1e-3))
    else:
        assert r.message

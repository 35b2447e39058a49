"""Adaptive tracking against model error (target: the nominal itself, no optimisation)."""
import numpy as np
import pytest

import fpirhc
from fpirhc.method.plant import TABLE1_EXACT, CoupledVanDerPol, approximate_params
from fpirhc.method.tracking import AdaptiveTracker, TrackingSettings


def test_exact_model_non_adaptive_realises_the_desired_response():
    plant = CoupledVanDerPol(TABLE1_EXACT)
    tr = AdaptiveTracker(plant, 1e-3, TrackingSettings(adaptive=False))
    z = np.array([[-1.0, 2.0], [0.5, -0.3]])
    track = np.array([[-1.1, 2.1], [0.4, -0.2], [3.0, -4.0]])
    F, r_des, r_def = tr.control(0.0, track, z)
    np.testing.assert_array_equal(r_des, r_def)
    # PD (t < t_switch): r_des = track'' + 2 L e' + L^2 e
    e, de = track[0] - z[0], track[1] - z[1]
    np.testing.assert_allclose(r_des, track[2] + 12 * de + 36 * e)
    np.testing.assert_allclose(plant.response(z, F), r_des, rtol=1e-12)


def test_adaptive_deformation_learns_a_constant_model_error():
    # model mass half the true one: the realised response is half the asked one; the deformation fixes it
    exact = CoupledVanDerPol(TABLE1_EXACT)
    model = CoupledVanDerPol(approximate_params(TABLE1_EXACT, {"m": (0.5, 1.5)}))
    tr = AdaptiveTracker(model, 1e-3, TrackingSettings(adaptive=True))
    z = np.array([[-1.0, 2.0], [0.5, -0.3]])
    track = np.array([z[0], z[1], [3.0, -4.0]])  # zero error: r_des = track''
    for _ in range(120):  # contraction 1 - A s / 2 = 0.75 per step for s = m_model / m = 0.5
        F, r_des, _ = tr.control(0.0, track, z)
        r = exact.response(z, F)
        tr.observe(r)
    np.testing.assert_allclose(r, r_des, rtol=1e-9)


def run_nominal(adaptive, T=3.0):
    return fpirhc.simulate("fig9", T=T, q0_offset=[0.3, -0.3], **{"tracking.target": "nominal",
                                                                  "tracking.adaptive": adaptive})


def test_adaptive_tracking_under_model_error_beats_non_adaptive():
    ad = run_nominal(True)
    assert ad.status is fpirhc.Status.OK
    s = ad.summary
    # bounded: never further than the initial offset (0.3 m) plus 10 %, and settled afterwards
    assert max(s["max_error_q1"], s["max_error_q2"]) < 0.33
    late = ad.steps[ad.steps.t > 1.5]
    assert np.abs(late.q1 - late.qN1).max() < 0.05 and np.abs(late.q2 - late.qN2).max() < 0.05
    non = run_nominal(False)
    assert non.status is fpirhc.Status.DIVERGED or non.summary["rms_error"] > 10 * s["rms_error"]

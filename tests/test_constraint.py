"""The constraint's open choices (issue 9): ``constraint.scale`` and ``constraint.velocity``.

Each reading is checked against an independent computation: the printed residual written out in numpy with
the plant's response evaluated point by point, central differences of Psi and of the reduced cost, the
identity of a change of variables in the multipliers, and IPOPT's optimum of the same NLP.
"""
from __future__ import annotations

import numpy as np
import pytest

from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import ConstraintSettings, HorizonProblem
from fpirhc.method.optimizer import OptimizerSettings, solve_horizon
from fpirhc.method.plant import TABLE1_EXACT, CoupledVanDerPol, ThirdOrderOscillator, approximate_params
from fpirhc.runs.config import ConfigError
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.simulate import simulate_config

MODEL = CoupledVanDerPol(approximate_params(TABLE1_EXACT))
COSTS_MID = HorizonCosts.from_params(1e-1, 6, 2e-1, 8, 1.0, 6, 1e1, 0.1)
COSTS9 = HorizonCosts.from_params(1e-3, 8, 1e-3, 8, 1e2, 6, 1e4, 0.1)
READINGS = [ConstraintSettings(scale=s, velocity=v) for s in ("acceleration", "position", "force")
            for v in ("forward", "backward", "central")]


def _problem(constraint, N=7, dt=1e-2, seed=0, costs=COSTS_MID):
    rng = np.random.default_rng(seed)
    z0 = rng.normal(size=(2, 2))
    nominal = rng.normal(size=(N, 2))
    hp = HorizonProblem(MODEL, z0, nominal, dt, costs, constraint)
    x = hp.initial_guess() + 0.1 * rng.normal(size=hp.nx)
    return hp, x


def _printed_residuals(hp, x, velocity):
    """(q(i+2) - 2 q(i+1) + q(i)) / dt^2 - q''(q(i), v(i), F(i)) with v from the named difference, in numpy."""
    P = hp.points(x)
    before = hp.z0[0] - hp.dt * hp.z0[1]
    Pm = np.vstack([before, P])  # Pm[i] is the point before P[i]
    _, F, _ = hp.split(x)
    c = np.empty((hp.D, hp.K))
    for i in range(hp.K):
        v = {"forward": (P[i + 1] - P[i]) / hp.dt, "backward": (P[i] - Pm[i]) / hp.dt,
             "central": (P[i + 1] - Pm[i]) / (2 * hp.dt)}[velocity]
        acc = (P[i + 2] - 2 * P[i + 1] + P[i]) / hp.dt ** 2
        c[:, i] = acc - MODEL.response(np.array([P[i], v]), F[:, i])
    return c


@pytest.mark.parametrize("c", READINGS, ids=lambda c: f"{c.velocity}-{c.scale}")
def test_residuals_are_the_printed_constraint_times_the_scale(c):
    hp, x = _problem(c)
    w = {"acceleration": np.ones(2), "position": np.full(2, hp.dt ** 2), "force": np.array(MODEL.params.m)}[c.scale]
    np.testing.assert_allclose(hp.weights, w, rtol=1e-14)
    np.testing.assert_allclose(hp.residuals(x), w[:, None] * _printed_residuals(hp, x, c.velocity),
                               rtol=1e-9, atol=1e-9 * np.abs(w).max())


@pytest.mark.parametrize("c", READINGS, ids=lambda c: f"{c.velocity}-{c.scale}")
def test_grad_psi_equals_central_differences(c):
    hp, x = _problem(c, seed=1)
    g = hp.grad(x)
    h = 1e-6
    E = np.eye(hp.nx) * h
    fd = (hp.psi(x + E) - hp.psi(x - E)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=2e-6, atol=2e-6 * np.abs(g).max())


@pytest.mark.parametrize("c", [ConstraintSettings("position"), ConstraintSettings("force", "central")],
                         ids=["position", "force-central"])
def test_a_scale_is_a_change_of_variables_in_the_multipliers(c):
    """Psi_w(q, F, mu) = Psi(q, F, w mu): its q, F blocks at mu are the unscaled ones at w mu, its lambda block
    is w c, and its Jacobian is T J T with T = diag(1, 1, w)."""
    hp_w, x = _problem(c, seed=2)
    hp, _ = _problem(ConstraintSettings(velocity=c.velocity), seed=2)
    DK = hp.D * hp.K
    t = np.concatenate([np.ones(2 * DK), np.repeat(hp_w.weights, hp.K)])
    g_w, g = hp_w.grad(x), hp.grad(t * x)
    np.testing.assert_allclose(g_w, t * g, rtol=1e-12, atol=1e-12 * np.abs(g_w).max())
    J_w, _ = hp_w.jacobian(x, dx=1e-7, mode="full")
    J, _ = hp.jacobian(t * x, dx=1e-7, mode="full")
    np.testing.assert_allclose(J_w, t[:, None] * J * t[None, :], rtol=1e-4, atol=1e-5 * np.abs(J_w).max())


@pytest.mark.parametrize("velocity", ["backward", "central"])
def test_rollout_adjoint_and_reduced_gradient(velocity):
    c = ConstraintSettings(scale="force", velocity=velocity)
    hp, _ = _problem(c, seed=3)
    F = np.random.default_rng(3).normal(size=(hp.D, hp.K))
    x = hp.feasible_point(F, polish=False)
    np.testing.assert_allclose(_printed_residuals(hp, x, velocity), 0.0, atol=1e-8)  # the rollout is the model
    gq, gF, _ = hp.split(hp.grad(x))
    np.testing.assert_allclose(gq, 0.0, atol=1e-9 * max(1.0, np.abs(gF).max()))  # the adjoint zeroes the q block
    h = 1e-6
    fd = np.array([(hp.reduced_cost(F + h * e.reshape(F.shape)) - hp.reduced_cost(F - h * e.reshape(F.shape))) / (2 * h)
                   for e in np.eye(F.size)]).reshape(F.shape)
    np.testing.assert_allclose(gF, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("velocity", ["backward", "central"])
def test_coloured_jacobian_covers_the_wider_band(velocity):
    hp, x = _problem(ConstraintSettings(velocity=velocity), N=14, seed=4)
    assert hp.band == 3
    J_full, n_full = hp.jacobian(x, mode="full")
    J_col, n_col = hp.jacobian(x, mode="coloured")
    assert n_col < n_full
    np.testing.assert_allclose(J_col, J_full, rtol=1e-12, atol=0)


def test_forward_acceleration_is_the_default_and_changes_nothing():
    hp0, x = _problem(ConstraintSettings())
    assert not hp0.reads_previous and hp0.band == 2 and not hp0.H[6][2].any() and (hp0.weights == 1).all()
    rng = np.random.default_rng(0)
    hp1 = HorizonProblem(MODEL, rng.normal(size=(2, 2)), rng.normal(size=(7, 2)), 1e-2, COSTS_MID)
    np.testing.assert_array_equal(hp0.grad(x), hp1.grad(x))


@pytest.mark.parametrize("velocity", ["backward", "central"])
def test_shooting_reaches_ipopts_optimum(velocity):
    pytest.importorskip("casadi")
    # IPOPT's tol = 1e-8 is absolute on the constraint: in position units (x dt^2) it would leave F at 1e-6
    c = ConstraintSettings(scale="force", velocity=velocity)
    rng = np.random.default_rng(5)
    z0 = np.array([[-4.0, 2.5], [0.3, -0.2]])
    nominal = z0[0] + 0.05 * np.cumsum(rng.normal(size=(8, 2)), axis=0)
    hp = HorizonProblem(MODEL, z0, nominal, 1e-2, COSTS_MID, c)
    sh = solve_horizon(hp, OptimizerSettings(rule="shooting", hessian="fd", iterations=100, tol=1e-9))
    ip = solve_horizon(hp, OptimizerSettings(rule="ipopt"))
    assert sh.success and ip.success
    # IPOPT's NLP (written symbolically) is this one: its optimum is stationary for fpirhc's grad Psi
    assert ip.grad_after < 1e-8 and sh.grad_after < 1e-9
    assert abs(sh.cost - ip.cost) <= 1e-12 * ip.cost
    # the force cost (alpha_F = 6) is flat at these small forces, so the optimum is ill-conditioned along some
    # forces: at |grad Psi| ~ 3e-10 they agree to a few 1e-6 (the forward reading: 2e-7)
    _, F_sh, lam_sh = hp.split(sh.x)
    _, F_ip, lam_ip = hp.split(ip.x)
    np.testing.assert_allclose(F_sh, F_ip, atol=2e-5 * max(1.0, np.abs(F_ip).max()))


def test_the_optimum_does_not_depend_on_the_scale_but_its_multipliers_do():
    sols = {}
    for scale in ("acceleration", "position", "force"):
        rng = np.random.default_rng(6)
        hp = HorizonProblem(MODEL, np.array([[-4.0, 2.5], [0.3, -0.2]]), -4 + 0.1 * rng.normal(size=(8, 2)), 1e-2,
                            COSTS_MID, ConstraintSettings(scale=scale))
        s = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=100, tol=1e-9))
        assert s.success
        sols[scale] = (hp.split(s.x), hp.weights)
    (_, F0, lam0), _ = sols["acceleration"]
    for scale in ("position", "force"):
        (_, F, lam), w = sols[scale]
        np.testing.assert_allclose(F, F0, atol=1e-7 * max(1.0, np.abs(F0).max()))
        np.testing.assert_allclose(lam * w[:, None], lam0, rtol=1e-5, atol=1e-8 * np.abs(lam0).max())


def test_keys_are_checked_before_anything_runs():
    with pytest.raises(ConfigError, match=r"^constraint.velocity='leapfrog' unknown; allowed: forward, backward, central$"):
        scenario_config("fig9", **{"constraint.velocity": "leapfrog"})
    with pytest.raises(ConfigError, match=r"^constraint.scale='newton' unknown"):
        scenario_config("fig9", **{"constraint.scale": "newton"})
    with pytest.raises(ConfigError, match="needs optimizer.hessian=fd"):
        scenario_config("fig9", **{"constraint.velocity": "central", "optimizer.rule": "shooting"})
    scenario_config("fig9", **{"constraint.velocity": "central", "optimizer.rule": "shooting", "optimizer.hessian": "fd"})
    with pytest.raises(ValueError, match="needs a second-order model"):
        HorizonProblem(ThirdOrderOscillator(), np.zeros((3, 1)), np.zeros((6, 1)), 1e-2, COSTS_MID,
                       ConstraintSettings(velocity="backward"))


def test_the_exact_hessian_with_another_velocity_is_refused_by_the_library_too():
    """The configuration's rule holds where the method is used directly: the closed loop refuses it before it
    runs, the shooting solver on a problem built by hand; with the forward-difference Hessian both run."""
    from fpirhc.method.closed_loop import ClosedLoop
    from fpirhc.method.tracking import TrackingSettings

    central = ConstraintSettings(velocity="central")
    shooting = OptimizerSettings(rule="shooting")
    with pytest.raises(ValueError, match="needs optimizer.hessian=fd"):
        ClosedLoop(MODEL, MODEL, COSTS_MID, shooting, TrackingSettings(), constraint=central)
    hp, _ = _problem(central)
    with pytest.raises(ValueError, match="needs optimizer.hessian=fd"):
        solve_horizon(hp, shooting)
    ClosedLoop(MODEL, MODEL, COSTS_MID, OptimizerSettings(rule="shooting", hessian="fd"), TrackingSettings(),
               constraint=central)
    assert solve_horizon(hp, OptimizerSettings(rule="shooting", hessian="fd")).iterations > 0


def test_defaults_keep_the_run_id_and_a_reading_gets_its_own():
    from fpirhc.runs.store import run_id

    assert run_id(scenario_config("fig9")) == "6f76f26719ddf940"
    assert run_id(scenario_config("fig9", **{"constraint.scale": "acceleration", "constraint.velocity": "forward"})) \
        == "6f76f26719ddf940"
    ids = {run_id(scenario_config("fig9", constraint={"scale": c.scale, "velocity": c.velocity})) for c in READINGS}
    assert len(ids) == len(READINGS)


def test_every_reading_runs_a_closed_loop_and_the_velocity_moves_it():
    out = {}
    for v in ("forward", "backward", "central"):
        r = simulate_config(scenario_config("fig4", T=0.3, **{"constraint.velocity": v}))
        assert r.status.value == "ok"
        out[v] = r.summary["rms_error"]
    assert len({round(v, 12) for v in out.values()}) == 3

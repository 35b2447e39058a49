"""Compiled kernels against the numpy reference (they must be transcriptions, to round-off)."""
import numpy as np
import pytest

from fpirhc.method import _kernels
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.optimizer import ITERATIVE_RULES, HorizonOptimizer, OptimizerSettings
from fpirhc.method.plant import (TABLE1_EXACT, CoupledVanDerPol, VanDerPol, VanDerPolChain, VanDerPolParams,
                          approximate_params, free_motion)

pytestmark = pytest.mark.skipif(not _kernels.enabled(), reason="numba not installed or FPIRHC_NUMBA=0")

COSTS = {
    "fig9": HorizonCosts.from_params(1e-3, 8, 1e-3, 8, 1e2, 6, 1e4, 0.1),
    "mid": HorizonCosts.from_params(1e-1, 6, 2e-1, 8, 1.0, 6, 1e1, 0.1),
    "untamed": HorizonCosts.from_params(3e-1, 3, 3e-1, 4, 2.0, 2, 1.0, 0.1, tamed=False),
}
PLANTS = {
    "coupled": CoupledVanDerPol(approximate_params(TABLE1_EXACT)),
    "single": VanDerPol(),
    "chain3": VanDerPolChain(VanDerPolParams(m=(1, 2, 1.5), k=(10, 15, 12), L0=(-5, 3, 11), b=(1.2, 1.3, 1.1),
                                             a=(.4, .5, .3))),
}


@pytest.mark.parametrize("cost", COSTS)
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("N", [4, 6, 20])
def test_grad_kernel_equals_reference(plant, cost, N):
    p = PLANTS[plant]
    rng = np.random.default_rng(N)
    hp = HorizonProblem(p, rng.normal(size=(2, p.dof)), rng.normal(size=(N, p.dof)), 1e-2, COSTS[cost])
    assert hp.backend == "numba"
    X = hp.initial_guess() + 0.1 * rng.normal(size=(5, hp.nx))
    ref = hp.grad_reference(X)
    np.testing.assert_allclose(hp.grad(X), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(hp.grad(X[0]), ref[0], rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_response_kernel_equals_reference():
    p = PLANTS["chain3"]
    z = np.random.default_rng(0).normal(size=(2, 3))
    F = np.array([0.1, -2.0, 3.0])
    batched = p.response(z[None], F[None])[0]  # the numpy path (batched input)
    np.testing.assert_allclose(p.response(z, F), batched, rtol=1e-14)


def test_numpy_backend_and_env_switch(monkeypatch):
    p = PLANTS["coupled"]
    hp = HorizonProblem(p, np.zeros((2, 2)), np.ones((6, 2)), 1e-3, COSTS["fig9"], backend="numpy")
    assert hp.backend == "numpy"
    monkeypatch.setenv("FPIRHC_NUMBA", "0")
    assert HorizonProblem(p, np.zeros((2, 2)), np.ones((6, 2)), 1e-3, COSTS["fig9"]).backend == "numpy"


@pytest.mark.parametrize("rule", ITERATIVE_RULES)
@pytest.mark.parametrize("jacobian", ["full", "coloured"])
@pytest.mark.parametrize("N", [6, 12])
def test_fused_solver_equals_python_loop(rule, jacobian, N):
    exact = CoupledVanDerPol(TABLE1_EXACT)
    _, Z, _ = free_motion(exact, T=1.0)
    z0 = Z[700].copy()
    z0[0] += 0.01
    hp = HorizonProblem(PLANTS["coupled"], z0, Z[700:700 + N, 0], 1e-3, COSTS["mid"])
    s = OptimizerSettings(rule=rule, iterations=12, jacobian_every=5, jacobian=jacobian)
    a = HorizonOptimizer(s, compiled=True).solve(hp)
    b = HorizonOptimizer(s, compiled=False).solve(hp)
    assert (a.status, a.iterations, a.grad_evals) == (b.status, b.iterations, b.grad_evals)
    assert a.grad_before == pytest.approx(b.grad_before, rel=1e-12)
    # forward differences at dx = 1e-10 amplify round-off differences; the iterates still agree closely
    assert a.grad_after == pytest.approx(b.grad_after, rel=1e-5)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-6, atol=1e-8 * np.abs(b.x).max())
    np.testing.assert_allclose(a.eigenvalues, b.eigenvalues, rtol=1e-5, atol=1e-6 * b.eigenvalues.max())


@pytest.mark.parametrize("p", [0.0, 1.0, 5.0, 8.0, 0.44, 1.2, 7.5])
def test_pow_equals_power(p):
    u = np.array([0.0, 1e-3, 0.37, 1.0, 2.5, 1e3])
    got = np.array([_kernels._pow(v, p) for v in u])
    np.testing.assert_allclose(got, u ** p, rtol=1e-14, atol=0)


@pytest.mark.parametrize("cost", COSTS)
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("N", [4, 6, 20])
def test_feasible_point_and_reduced_cost_kernels_equal_reference(plant, cost, N):
    p = PLANTS[plant]
    rng = np.random.default_rng(N + 1)
    args = (p, rng.normal(size=(2, p.dof)), rng.normal(size=(N, p.dof)), 1e-2, COSTS[cost])
    hp, ref = HorizonProblem(*args), HorizonProblem(*args, backend="numpy")
    feasible, reduced_cost = _kernels.make_feasible_kernel(hp)
    F = rng.normal(size=(p.dof, hp.K))
    for polish in (False, True):
        want = ref.feasible_point(F, polish=polish)
        got = feasible(F, polish)
        (qg, Fg, lg), (qw, Fw, lw) = hp.split(got), ref.split(want)
        for g, w in ((qg, qw), (lg, lw)):
            np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12 * np.abs(w).max())
        # polishing adds m c, c the residual's round-off (~ eps |S| |q|): F agrees to that level
        atol = 10 * np.finfo(float).eps * np.abs(hp.S).max() * max(1.0, np.abs(qw).max()) * max(p.params.m)
        np.testing.assert_allclose(Fg, Fw, rtol=0, atol=atol if polish else 0.0)
    assert reduced_cost(F) == pytest.approx(float(ref.reduced_cost(F)), rel=1e-12)


@pytest.mark.parametrize("N", [6, 20])
def test_shooting_kernel_equals_numpy_loop(N):
    exact, model = CoupledVanDerPol(TABLE1_EXACT), CoupledVanDerPol(approximate_params(TABLE1_EXACT))
    _, Z, _ = free_motion(exact, T=1.0)
    z0 = Z[700].copy()
    z0[0] += [1.0, -0.5]
    hp = HorizonProblem(model, z0, Z[700:700 + N, 0], 1e-3, COSTS["fig9"])
    s = OptimizerSettings(rule="shooting", iterations=30, tol=1e-10)
    fast, slow = HorizonOptimizer(s).solve(hp), HorizonOptimizer(s, compiled=False).solve(hp)
    assert fast.success and slow.success
    # the same iteration to round-off: the line-search and Hessian-shift decisions agree
    assert abs(fast.iterations - slow.iterations) <= 1
    assert fast.cost == pytest.approx(slow.cost, rel=1e-12)
    np.testing.assert_allclose(hp.split(fast.x)[1], hp.split(slow.x)[1], rtol=0, atol=1e-6)
    assert fast.grad_after <= 1e-10 and fast.grad_evals > 0


@pytest.mark.parametrize("cost", COSTS)
@pytest.mark.parametrize("plant", PLANTS)
def test_cost_and_estimate_kernels_equal_reference(plant, cost):
    p = PLANTS[plant]
    rng = np.random.default_rng(7)
    args = (p, rng.normal(size=(2, p.dof)), rng.normal(size=(9, p.dof)), 1e-2, COSTS[cost])
    hp, ref = HorizonProblem(*args), HorizonProblem(*args, backend="numpy")
    x = hp.initial_guess() + 0.3 * rng.normal(size=hp.nx)
    assert hp.cost(x) == pytest.approx(float(ref.cost_reference(x)), rel=1e-13)
    F = rng.normal(size=(p.dof, hp.K))
    np.testing.assert_allclose(hp.estimate(F), ref.estimate(F), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("plant", PLANTS)
def test_free_motion_kernel_equals_euler_steps(plant):
    p = PLANTS[plant]

    def euler_step(p, z, F, dt):  # explicit Euler with the numpy response (a batch of one state)
        r = p.response(z[None], F[None])[0]
        return np.stack([z[0] + dt * z[1], z[1] + dt * r]), r

    z0 = np.random.default_rng(3).normal(size=(2, p.dof))
    t, Z, R = free_motion(p, T=0.5, dt=1e-3, z0=z0)
    z = z0.copy()
    for s in range(len(t) - 1):
        np.testing.assert_allclose(Z[s], z, rtol=1e-12, atol=1e-12)
        z, r = euler_step(p, z, np.zeros(p.dof), 1e-3)
        np.testing.assert_allclose(R[s], r, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Z[-1], z, rtol=1e-12, atol=1e-12)


def _closed_loop(scenario, compiled, **overrides):
    from fpirhc.method.closed_loop import ClosedLoop
    from fpirhc.runs.simulate import build
    from fpirhc.runs.scenarios import scenario_config

    cfg = scenario_config(scenario, **overrides)
    c = build(cfg)
    loop = ClosedLoop(c.exact, c.model, c.costs, c.optimizer, c.tracking, cfg.horizon, cfg.dt, compiled=compiled)
    _, Z, _ = free_motion(c.exact, cfg.T + (cfg.horizon + 1) * cfg.dt, cfg.dt)
    return loop.run(cfg.T, Z)


@pytest.mark.parametrize("scenario, overrides", [
    ("fig9", {}), ("fig5", {}), ("fig5_nonadaptive", {}), ("fig4", {}),
    ("fig9", {"tracking.t_switch": 0.0}), ("fig9", {"tracking.integral_from": "start", "tracking.sign": 1.0}),
    ("fig9", {"optimizer.rule": "newton"}),  # diverges in the first horizon: same step, same message
    ("fig9", {"tracking.integral_from": "start"}),
])
def test_compiled_tracking_steps_equal_the_python_loop(scenario, overrides):
    fast = _closed_loop(scenario, True, T=1.2, **overrides)
    slow = _closed_loop(scenario, False, T=1.2, **overrides)
    assert (fast.status, fast.message) == (slow.status, slow.message)
    # undamped newton overflows on fig9; the deformation sign as printed (+1) diverges (DESIGN.md 3)
    bad = overrides.get("optimizer.rule") == "newton" or overrides.get("tracking.sign") == 1.0
    assert fast.status.value == ("diverged" if bad else "ok")
    assert len(fast.steps) == len(slow.steps) > 0
    for col in slow.steps.columns:
        a, b = fast.steps[col].to_numpy(), slow.steps[col].to_numpy()
        if a.dtype.kind == "f":
            scale = max(1.0, float(np.nanmax(np.abs(b)))) if np.isfinite(b).any() else 1.0
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * scale, err_msg=col)
        else:
            np.testing.assert_array_equal(a, b, err_msg=col)

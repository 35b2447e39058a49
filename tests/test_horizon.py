"""Horizon problem: layout, residuals against an independent Euler integration, grad Psi against FD of Psi."""
import numpy as np
import pytest

from fpirhc.method.costs import HorizonCosts, PowerCost
from fpirhc.method.horizon import HorizonProblem, difference_stencils
from fpirhc.method.plant import (TABLE1_EXACT, CoupledVanDerPol, ThirdOrderOscillator, VanDerPolChain, VanDerPolParams,
                          approximate_params, euler_step)

COSTS9 = HorizonCosts.from_params(1e-3, 8, 1e-3, 8, 1e2, 6, 1e4, 0.1)
# moderate scales so that at random points every term of grad Psi is of comparable size
COSTS_MID = HorizonCosts.from_params(1e-1, 6, 2e-1, 8, 1.0, 6, 1e1, 0.1)
COSTS_UNTAMED = HorizonCosts.from_params(3e-1, 3, 3e-1, 4, 2.0, 2, 1.0, 0.1, tamed=False)

PLANTS = {
    "coupled": CoupledVanDerPol(approximate_params(TABLE1_EXACT)),
    "chain3": VanDerPolChain(VanDerPolParams(m=(1, 2, 1.5), k=(10, 15, 12), L0=(-5, 3, 11), b=(1.2, 1.3, 1.1),
                                             a=(.4, .5, .3))),
    "third_order": ThirdOrderOscillator(),
}


def random_problem(plant, N, costs, seed=0, dt=1e-2):
    rng = np.random.default_rng(seed)
    z0 = rng.normal(size=(plant.order, plant.dof))
    nominal = rng.normal(size=(N, plant.dof))
    hp = HorizonProblem(plant, z0, nominal, dt, costs)
    x = hp.initial_guess() + 0.1 * rng.normal(size=hp.nx)
    return hp, x


def test_paper_layout_for_N6_D2():
    hp, _ = random_problem(PLANTS["coupled"], 6, COSTS9)
    assert (hp.N, hp.K, hp.nx) == (6, 4, 24)
    x = np.arange(24.0)
    q, F, lam = hp.split(x)
    # x1..x4 = q1(3..6), x5..x8 = q2(3..6), x9..x12 = F1(1..4), ..., x21..x24 = lambda2(1..4)
    np.testing.assert_array_equal(q, [[0, 1, 2, 3], [4, 5, 6, 7]])
    np.testing.assert_array_equal(F, [[8, 9, 10, 11], [12, 13, 14, 15]])
    np.testing.assert_array_equal(lam, [[16, 17, 18, 19], [20, 21, 22, 23]])
    np.testing.assert_array_equal(hp.join(q, F, lam), x)


def test_initial_guess_and_fixed_points():
    hp, _ = random_problem(PLANTS["coupled"], 6, COSTS9)
    q, F, lam = hp.split(hp.initial_guess())
    np.testing.assert_array_equal(q, hp.nominal[2:].T)
    assert not F.any() and not lam.any()
    P = hp.points(hp.initial_guess())
    np.testing.assert_allclose(P[0], hp.z0[0])
    np.testing.assert_allclose(P[1], hp.z0[0] + hp.dt * hp.z0[1])


def test_stencils():
    S = difference_stencils(3, 0.5)
    np.testing.assert_allclose(S[0], [1, 0, 0, 0])
    np.testing.assert_allclose(S[2], np.array([1, -2, 1, 0]) / 0.25)
    np.testing.assert_allclose(S[3], np.array([-1, 3, -3, 1]) / 0.125)


@pytest.mark.parametrize("name", PLANTS)
def test_residuals_zero_on_euler_trajectory_nonzero_off_it(name):
    plant = PLANTS[name]
    N, dt = 10, 1e-2
    rng = np.random.default_rng(3)
    z = rng.normal(size=(plant.order, plant.dof))
    hp = HorizonProblem(plant, z, rng.normal(size=(N, plant.dof)), dt, COSTS_MID)
    F = rng.normal(size=(hp.K, plant.dof))
    # independent reference: the plant's own Euler step, K times; q after s steps is point s+1
    qs = [z[0].copy()]
    for i in range(N - 1):
        z, _ = euler_step(plant, z, F[i] if i < hp.K else np.zeros(plant.dof), dt)
        qs.append(z[0].copy())
    qs = np.array(qs)
    x = hp.join(qs[plant.order:].T, F.T, np.zeros((plant.dof, hp.K)))
    res = hp.residuals(x)
    # round-off of an n-th difference: a few eps * |q| * |S|
    assert np.abs(res).max() < 1e-12 * np.abs(hp.S).max()
    np.testing.assert_allclose(hp.estimate(F.T), qs, atol=1e-12)
    x_off = x.copy()
    x_off[hp.K // 2] += 1e-3  # move one optimised point
    assert np.abs(hp.residuals(x_off)).max() > 1e-3 / dt ** plant.order / 2


@pytest.mark.parametrize("N", [6, 10, 20])
@pytest.mark.parametrize("name", PLANTS)
@pytest.mark.parametrize("costs", [COSTS_MID, COSTS_UNTAMED], ids=["tamed", "untamed"])
def test_grad_matches_central_difference_of_psi(name, N, costs):
    hp, x = random_problem(PLANTS[name], N, costs, seed=N)
    g = hp.grad(x)
    h = 1e-6
    E = np.eye(hp.nx) * h
    fd = (hp.psi(x + E) - hp.psi(x - E)) / (2 * h)
    rel = np.abs(fd - g).max() / np.abs(g).max()
    assert rel < 1e-6, rel


def test_grad_is_batched():
    hp, x = random_problem(PLANTS["coupled"], 8, COSTS9)
    X = np.stack([x, 2 * x, -x])
    G = hp.grad(X)
    for i in range(3):
        np.testing.assert_array_equal(G[i], hp.grad(X[i]))
    assert hp.psi(X).shape == (3,)


def test_horizon_too_short_raises():
    with pytest.raises(ValueError, match="too short"):
        HorizonProblem(PLANTS["coupled"], np.zeros((2, 2)), np.zeros((3, 2)), 1e-3, COSTS9)
    with pytest.raises(ValueError, match="too short"):  # order 3 needs N >= 5
        HorizonProblem(PLANTS["third_order"], np.zeros((3, 1)), np.zeros((4, 1)), 1e-3, COSTS9)


def test_power_cost_values():
    c = PowerCost(A=1e-2, alpha=6, M=0.1)
    assert c.value(1e-2) == pytest.approx(np.log(1.1))
    assert PowerCost(A=1e-2, alpha=6, tamed=False).value(2e-2) == pytest.approx(64.0)
    e = np.linspace(-0.05, 0.05, 11)
    h = 1e-8
    np.testing.assert_allclose(c.derivative(e), (c.value(e + h) - c.value(e - h)) / (2 * h), rtol=1e-5, atol=1e-8)
    with pytest.raises(ValueError, match="alpha"):
        PowerCost(A=1.0, alpha=0.5)


# ---- single shooting: rollout, adjoint multipliers, reduced gradient ---------------------------------
@pytest.mark.parametrize("name", PLANTS)
def test_rollout_is_the_euler_integration_and_is_batched(name):
    plant = PLANTS[name]
    hp, _ = random_problem(plant, 9, COSTS_MID, seed=5)
    rng = np.random.default_rng(6)
    FB = rng.normal(size=(3, plant.dof, hp.K))
    QB = hp.rollout(FB)
    for b in range(3):
        # independent reference: the plant's Euler step from z0; the position after s steps is point s+1
        z, qs = hp.z0.copy(), [hp.z0[0].copy()]
        for i in range(hp.N - 1):
            z, _ = euler_step(plant, z, FB[b][:, i] if i < hp.K else np.zeros(plant.dof), hp.dt)
            qs.append(z[0].copy())
        np.testing.assert_allclose(QB[b], np.array(qs)[plant.order:].T, rtol=0, atol=1e-12)
        # a single state goes through the compiled response where there is one: equal to round-off
        np.testing.assert_allclose(QB[b], hp.rollout(FB[b]), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("N", [6, 10])
@pytest.mark.parametrize("name", PLANTS)
def test_multipliers_zero_the_q_block_and_give_the_reduced_gradient(name, N):
    hp, _ = random_problem(PLANTS[name], N, COSTS_MID, seed=10 + N)
    F = np.random.default_rng(N).normal(size=(hp.D, hp.K))
    x = hp.feasible_point(F, polish=False)
    q, F_x, lam = hp.split(x)
    np.testing.assert_array_equal(F_x, F)
    gq, gF, c = hp.split(hp.grad(x))
    # scale of the terms that cancel in the q block: lambda times the largest stencil weight
    scale = np.abs(lam).max() * np.abs(hp.S).max()
    assert np.abs(gq).max() < 1e-12 * scale, (np.abs(gq).max(), scale)
    assert np.abs(c).max() < 1e-12 * np.abs(hp.S).max() * max(1.0, np.abs(q).max())
    # the F block is the gradient of the reduced cost: central difference of cost(rollout(F), F)
    h = 1e-6
    fd = np.empty_like(F)
    for j in range(hp.D):
        for i in range(hp.K):
            E = np.zeros_like(F)
            E[j, i] = h
            fd[j, i] = (hp.reduced_cost(F + E) - hp.reduced_cost(F - E)) / (2 * h)
    rel = np.abs(fd - gF).max() / np.abs(gF).max()
    assert rel < 1e-6, rel


def test_polish_removes_the_rollout_round_off_of_the_residuals():
    # the paper's grid: dt = 1e-3, |q| ~ 5 m; c of the bare rollout carries eps |q| / dt^2 ~ 1e-9
    plant = PLANTS["coupled"]
    hp = HorizonProblem(plant, np.array([[-4.0, 3.5], [0.3, -0.2]]), np.full((10, 2), [-4.0, 3.5]), 1e-3, COSTS9)
    F = np.random.default_rng(1).normal(0.0, 5.0, size=(2, hp.K))
    raw, pol = hp.feasible_point(F, polish=False), hp.feasible_point(F)
    np.testing.assert_array_equal(hp.split(raw)[0], hp.split(pol)[0])  # q untouched
    np.testing.assert_allclose(hp.split(pol)[1], F, rtol=0, atol=1e-8)  # F moves by round-off only
    c_raw, c_pol = (np.abs(hp.split(hp.grad(v))[2]).max() for v in (raw, pol))
    assert c_pol < 1e-12 and c_pol < c_raw / 100, (c_raw, c_pol)

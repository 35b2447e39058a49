"""Horizon optimiser: the three step rules behind one interface."""
import numpy as np
import pytest

from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.optimizer import STEP_RULES, HorizonStatus, OptimizerSettings, solve_horizon
from fpirhc.method.plant import TABLE1_EXACT, CoupledVanDerPol, free_motion
from dataclasses import replace

COSTS4 = HorizonCosts.from_params(1e-2, 6, 1e-2, 6, 1.0, 6, 0.0, 0.1)
from fig9_horizon import COSTS9, fig9_problem  # noqa: E402 - tests/ helper


def offset_problem(costs, offset=0.01, k=700, N=6, coupled=False):
    """A horizon with the plant 1 cm off the nominal (the fig4 set-up: approx = exact, decoupled)."""
    p = TABLE1_EXACT if coupled else replace(TABLE1_EXACT, k12=0.0)
    plant = CoupledVanDerPol(p)
    _, Z, _ = free_motion(plant, T=1.0)
    z0 = Z[k].copy()
    z0[0] += offset
    return HorizonProblem(plant, z0, Z[k:k + N, 0], 1e-3, costs)


@pytest.mark.parametrize("rule", ["newton", "lm"])
@pytest.mark.parametrize("N", [6, 10])
def test_newton_and_lm_cut_gradient_by_1e4_within_10_steps(rule, N):
    hp = offset_problem(COSTS4, N=N)
    sol = solve_horizon(hp, OptimizerSettings(rule=rule, iterations=10))
    assert sol.success and sol.iterations == 10
    assert sol.grad_before == pytest.approx(np.linalg.norm(hp.grad(hp.initial_guess())))
    assert sol.grad_after == pytest.approx(np.linalg.norm(hp.grad(sol.x)))
    assert sol.grad_after <= 1e-4 * sol.grad_before, (sol.grad_before, sol.grad_after)
    # a converged point satisfies the constraints: the residual norm is part of |grad Psi|
    assert sol.residual_norm <= sol.grad_after


def test_transpose_step_is_bounded_by_the_deformation():
    # each transpose step moves x by at most atanh(1/2) - x* = 0.29 (DESIGN.md 3), whatever |J^T g|
    hp = offset_problem(COSTS4)
    x0 = hp.initial_guess()
    sol = solve_horizon(hp, OptimizerSettings(rule="transpose", iterations=1))
    step = np.linalg.norm(sol.x - x0)
    assert 0.2 < step <= np.arctanh(0.5) - 0.2594563670316659 + 1e-12


def test_transpose_as_measured_in_design_raises_the_gradient():
    # DESIGN.md 3, measured: transpose with A = 1e-3 raised |grad Psi| from 2e4 to 3e5 on this horizon.
    # Recorded as the paper's rule behaves, not hidden: the test fails if that behaviour changes.
    sol = solve_horizon(offset_problem(COSTS4), OptimizerSettings(rule="transpose", iterations=10))
    assert 1e4 < sol.grad_before < 3e4
    assert sol.grad_after > 10 * sol.grad_before


def test_undamped_newton_overflows_on_fig9_costs_and_reports_it():
    sol = solve_horizon(offset_problem(COSTS9), OptimizerSettings(rule="newton", iterations=21))
    assert sol.status is HorizonStatus.NONFINITE and not sol.success
    assert "non-finite" in sol.message
    assert np.all(np.isfinite(sol.x)) and np.isfinite(sol.grad_after)
    assert sol.iterations < 21


def test_jacobian_every_and_counters():
    hp = offset_problem(COSTS4)
    s = OptimizerSettings(rule="transpose", iterations=21, jacobian_every=10, jacobian="full")
    sol = solve_horizon(hp, s)
    # 1 initial gradient + 21 steps + 3 Jacobians (steps 0, 10, 20) of nx rows each
    assert sol.grad_evals == 1 + 21 + 3 * hp.nx
    assert sol.eigenvalues.shape == (hp.nx,)
    sol0 = solve_horizon(hp, OptimizerSettings(iterations=0))
    assert sol0.iterations == 0 and sol0.jacobian is None and sol0.grad_after == sol0.grad_before


@pytest.mark.parametrize("rule", STEP_RULES)
def test_every_rule_returns_the_same_record(rule):
    if rule == "ipopt":
        pytest.importorskip("casadi")
    sol = solve_horizon(offset_problem(COSTS9, coupled=True), OptimizerSettings(rule=rule, iterations=3))
    for name in ("grad_before", "grad_after", "residual_norm", "cost"):
        assert np.isfinite(getattr(sol, name))
    assert sol.x.shape == (24,)


def test_bad_settings():
    with pytest.raises(ValueError, match="allowed: transpose, newton, lm"):
        OptimizerSettings(rule="gauss")
    with pytest.raises(ValueError, match="jacobian_every"):
        OptimizerSettings(jacobian_every=0)


def test_ipopt_reference_finds_the_forces_the_fpi_rules_miss():
    pytest.importorskip("casadi")
    # plant 1 m / -0.5 m off the nominal, fig9 costs, Table 1 model: the force penalty is flat at F = 0
    hp = fig9_problem()
    ref = solve_horizon(hp, OptimizerSettings(rule="ipopt"))
    assert ref.success and ref.grad_after < 1e-6 * ref.grad_before
    assert ref.grad_after == pytest.approx(np.linalg.norm(hp.grad(ref.x)))
    _, F_ref, _ = hp.split(ref.x)
    lm = solve_horizon(hp, OptimizerSettings(rule="lm", iterations=50))
    _, F_lm, _ = hp.split(lm.x)
    # measured: IPOPT's forces are 4-8 N, LM stalls near F = 0 with |grad Psi| ~ 2e-4 and a cost only
    # ~0.0025 higher: the optimum is real but the landscape in F is extremely flat
    assert np.abs(F_ref).min() > 1.0 and np.abs(F_lm).max() < 1e-2
    assert ref.cost <= lm.cost


@pytest.mark.parametrize("N", [6, 20])
def test_shooting_reaches_a_local_minimum_to_tol(N):
    hp = fig9_problem(N=N)
    sol = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=40, tol=1e-10))
    assert sol.success and sol.status is HorizonStatus.DONE, sol.message
    assert sol.grad_after <= 1e-10 and sol.grad_after == pytest.approx(np.linalg.norm(hp.grad(sol.x)))
    assert sol.iterations < 40 and sol.residual_norm <= sol.grad_after
    # a minimum, not just a stationary point: the reduced cost rises along random directions
    _, F, _ = hp.split(sol.x)
    rng = np.random.default_rng(0)
    phi = hp.reduced_cost(F)
    for _ in range(20):
        d = rng.normal(size=F.shape)
        assert hp.reduced_cost(F + 1e-2 * d) > phi and hp.reduced_cost(F - 1e-2 * d) > phi


def test_shooting_matches_the_ipopt_optimum():
    pytest.importorskip("casadi")
    hp = fig9_problem()
    ref = solve_horizon(hp, OptimizerSettings(rule="ipopt"))
    sol = solve_horizon(hp, OptimizerSettings(rule="shooting", tol=1e-10))
    assert ref.success and sol.success
    assert sol.cost == pytest.approx(ref.cost, rel=1e-10)
    np.testing.assert_allclose(hp.split(sol.x)[1], hp.split(ref.x)[1], rtol=0, atol=1e-5)  # F in N
    assert sol.grad_after <= ref.grad_after  # IPOPT (tol 1e-8) stops at |grad Psi| ~ 1e-9


@pytest.mark.parametrize("hessian", ["exact", "fd"])
def test_shooting_on_the_third_order_plant(hessian):
    from fpirhc.method.plant import ThirdOrderOscillator

    costs = HorizonCosts.from_params(1e-1, 6, 2e-1, 8, 1.0, 6, 1e1, 0.1)
    plant = ThirdOrderOscillator()
    rng = np.random.default_rng(2)
    hp = HorizonProblem(plant, rng.normal(size=(3, 1)), rng.normal(size=(12, 1)), 1e-2, costs)
    sol = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=60, tol=1e-10, hessian=hessian))
    assert sol.success, sol.message
    assert sol.grad_after <= 1e-10


def test_shooting_stopped_early_says_so():
    sol = solve_horizon(fig9_problem(), OptimizerSettings(rule="shooting", iterations=2))
    assert sol.status is HorizonStatus.NOT_CONVERGED and not sol.success
    assert sol.iterations == 2 and "tol" in sol.message
    assert sol.grad_after > 1e-10


def test_bad_shooting_settings():
    with pytest.raises(ValueError, match="optimizer.tol"):
        OptimizerSettings(tol=-1.0)
    with pytest.raises(ValueError, match="optimizer.hessian_step"):
        OptimizerSettings(hessian_step=0.0)


@pytest.mark.parametrize("record", [False, True])  # with the record: nan eigenvalues, not an exception
def test_shooting_from_an_overflowing_start_reports_nonfinite(record):
    from fpirhc.method.optimizer import HorizonOptimizer

    hp = fig9_problem()
    x0 = hp.initial_guess()
    x0[hp.D * hp.K:2 * hp.D * hp.K] = 1e300  # forces whose rollout overflows
    with np.errstate(all="ignore"):
        sol = HorizonOptimizer(OptimizerSettings(rule="shooting", record_eigenvalues=record)).solve(hp, x0)
    assert sol.status is HorizonStatus.NONFINITE and not sol.success
    assert "non-finite" in sol.message and sol.iterations == 0
    if record:  # the final Jacobian of an overflowed iterate is not finite: its spectrum is recorded as nan
        assert sol.eigenvalues is not None and np.isnan(sol.eigenvalues).all()

"""The exact second derivatives of the shooting rule (method/_hessian_kernels.py) and its Riccati Newton step
(method/_riccati_kernels.py) against independent references.

- the second plant functions against central differences of the plants' first partials;
- the exact reduced Hessian (second-order adjoint, H v column by column) against central differences of the
  reduced gradient (the F block of grad Psi at the rollout), for the coupled, chain and third-order plants;
- the Riccati Newton step against a dense solve with that Hessian (uncorrected), and its convex damped model
  being a descent direction bounded by |grad| / mu; the copy compiled for the paper's (2, 2) window equal to
  the generic one bit for bit;
- shooting with the exact Hessian converging to the minimum the forward-difference one finds.
"""
from __future__ import annotations

import numpy as np
import pytest

from fpirhc.method._compile import Kernel, as_c
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.optimizer import OptimizerSettings, solve_horizon
from fpirhc.method.plant import (TABLE1_EXACT, CoupledVanDerPol, ThirdOrderOscillator, VanDerPolChain,
                                 VanDerPolParams, approximate_params, evaluate)

_evaluate = Kernel(evaluate)

from fig9_horizon import COSTS9, fig9_problem  # noqa: E402 - tests/ helper
from riccati_checks import check_convex_step, check_newton_system  # noqa: E402 - tests/ helper
from riccati_checks import direction as _direction  # noqa: E402
from riccati_checks import exact_hessian as _exact_hessian, reduced_grad as _reduced_grad  # noqa: E402
MILD = HorizonCosts.from_params(1e-1, 4, 2e-1, 4, 1.0, 4, 1e-1, 0.1)


def _fig9_problem(N=10):
    return fig9_problem(N)


def _chain3(N=9):
    p = VanDerPolParams(m=(1.0, 2.0, 1.5), k=(10.0, 15.0, 12.0), L0=(-5.0, 3.0, 11.0), b=(1.2, 1.3, 1.1),
                        a=(0.4, 0.5, 0.45), sigma=1.2, k12=16.0, L12=8.0)
    rng = np.random.default_rng(3)
    z0 = np.array([[-5.1, 3.2, 10.8], [0.3, -0.2, 0.1]])
    nominal = z0[0] + 0.05 * rng.normal(size=(N, 3))
    return HorizonProblem(VanDerPolChain(p), z0, nominal, 1e-2, MILD)


def _third_order(N=12):
    rng = np.random.default_rng(2)
    return HorizonProblem(ThirdOrderOscillator(), rng.normal(size=(3, 1)), rng.normal(size=(N, 1)), 1e-2, MILD)


PROBLEMS = {"coupled": _fig9_problem, "chain3": _chain3, "third_order": _third_order}


def _forces(hp, kind):
    """Forces at which the Hessian is checked: 0 (the paper's start), random, and near the optimum."""
    DK = hp.D * hp.K
    if kind == "zero":
        return np.zeros(DK)
    if kind == "random":
        scale = 20.0 if hp.costs is COSTS9 else 0.5
        return np.random.default_rng(DK).normal(scale=scale, size=DK)
    sol = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=60, record_eigenvalues=False))
    return hp.split(sol.x)[1].ravel().copy()


@pytest.mark.parametrize("plant", [CoupledVanDerPol(approximate_params(TABLE1_EXACT)), _chain3().plant,
                                   ThirdOrderOscillator()], ids=["coupled", "chain3", "third_order"])
def test_second_plant_function_is_the_derivative_of_the_partials(plant):
    n, D = plant.order, plant.dof
    rng = np.random.default_rng(5)
    z = as_c(rng.normal(size=(n, D)) + (np.arange(D) * 8.0 - 5.0 if D > 1 else 0.0))  # coupling d away from 0
    F = as_c(rng.normal(size=D))
    w = as_c(rng.normal(size=D))
    hzz, hzF = plant.second_derivatives(z, F, w)  # the compiled second plant function

    def wdz(zz, FF):  # sum_j w_j dr_j/dz (n, D) and dr_j/dF (D,)
        _, DZ, DF = plant._eval(zz, FF)
        return np.einsum("j,jmk->mk", w, DZ), w @ DF

    h = 1e-6
    for m in range(n):
        for k in range(D):
            e = np.zeros((n, D))
            e[m, k] = h
            fd = (wdz(z + e, F)[0] - wdz(z - e, F)[0]) / (2 * h)
            # central differences: truncation O(h^2 r''''), round-off O(eps |dz| / h) ~ 1e-9
            np.testing.assert_allclose(hzz[m, k], fd, rtol=1e-6, atol=1e-7)
    for l in range(D):
        e = np.zeros(D)
        e[l] = h
        fdF = (wdz(z, F + e)[0] - wdz(z, F - e)[0]) / (2 * h)
        np.testing.assert_allclose(hzF[:, :, l], fdF, atol=1e-7)  # control-affine: dr/dF depends on z only


@pytest.mark.parametrize("kind", ["zero", "random", "optimum"])
@pytest.mark.parametrize("name", list(PROBLEMS))
def test_exact_reduced_hessian_equals_central_differences(name, kind):
    hp = PROBLEMS[name]()
    F = _forces(hp, kind)
    Hm = _exact_hessian(hp, F)
    np.testing.assert_allclose(Hm, Hm.T, rtol=0, atol=1e-12 * np.abs(Hm).max())
    Hc = np.empty_like(Hm)

    def central(c, h):
        e = np.zeros(F.size)
        e[c] = h
        return (_reduced_grad(hp, F + e) - _reduced_grad(hp, F - e)) / (2 * h)

    for c in range(F.size):
        h = 1e-3 * max(1.0, abs(F[c]))
        Hc[:, c] = (4.0 * central(c, h / 2) - central(c, h)) / 3.0  # Richardson: truncation O(h^4)
    # central differences of the reduced gradient, extrapolated: truncation O(h^4 phi^(6)), round-off
    # O(eps |g| / h); compared relative to the largest entry (the fig9 costs, alpha = 8 on a 1 mm scale, make
    # the entries span many decades)
    np.testing.assert_allclose(Hm, Hc, rtol=0, atol=1e-6 * np.abs(Hm).max())


@pytest.mark.parametrize("kind", ["zero", "random", "optimum"])
@pytest.mark.parametrize("name", list(PROBLEMS))
def test_riccati_step_solves_the_newton_system(name, kind):
    hp = PROBLEMS[name]()
    # the exact model reports whether H is positive definite (the recursion's pivots are its inertia; tau = 0:
    # no margin); eigenvalues within round-off of 0 (1e-9 of the largest) are not judged
    check_newton_system(hp, as_c(_forces(hp, kind)))


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_damped_convex_step_is_a_bounded_descent_direction(name):
    hp = PROBLEMS[name]()
    check_convex_step(hp, as_c(_forces(hp, "zero")), (1e-6, 1e-3, 1.0))


@pytest.mark.parametrize("kind", ["zero", "random", "optimum"])
def test_sized_newton_step_is_the_generic_one_bit_for_bit(kind):
    # the paper's (2, 2) window runs a copy compiled with the sizes as constants: the same operations in the
    # same order, so the same step to the last bit, and the same verdict on the Hessian's inertia
    hp = _fig9_problem(12)
    assert (hp.plant.order, hp.D) == (2, 2)
    F = as_c(_forces(hp, kind))
    codes = set()
    for tau, mu, convex in ((-1.0, 0.0, False), (0.0, 0.0, False), (1e-8, 0.0, False), (1e-8, 1e-3, True)):
        d, g, dg, gg = (np.full(F.size, np.nan) for _ in range(4))
        code = _direction(hp.H, hp.plant.second, F, tau, mu, convex, d, g, True)
        assert code == _direction(hp.H, hp.plant.second, F, tau, mu, convex, dg, gg, False)
        codes.add(code)
        if code == 0:
            assert np.isfinite(d).all()
            np.testing.assert_array_equal(d, dg)
    assert 0 in codes


def test_fig9_hessian_at_zero_force_is_indefinite_and_positive_at_the_optimum():
    # why the step needs an inertia correction: at the paper's start F = 0 the reduced Hessian is not positive
    # definite; at the minimum it is, and the exact model is taken there (quadratic convergence)
    hp = _fig9_problem()
    assert np.linalg.eigvalsh(_exact_hessian(hp, _forces(hp, "zero"))).min() < 0
    F = as_c(_forces(hp, "optimum"))
    assert np.linalg.eigvalsh(_exact_hessian(hp, F)).min() > 0
    d, g = np.empty(F.size), np.empty(F.size)
    assert _direction(hp.H, hp.plant.second, F, 1e-8, 0.0, False, d, g, True) == 0


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_exact_and_fd_shooting_reach_the_same_minimum(name):
    hp = PROBLEMS[name]()
    sols = {h: solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=60, tol=1e-10, hessian=h,
                                                    record_eigenvalues=False)) for h in ("exact", "fd")}
    for s in sols.values():
        assert s.success, s.message
        assert s.grad_after <= 1e-10
    assert sols["exact"].cost == pytest.approx(sols["fd"].cost, rel=1e-10)
    Fe, Ff = hp.split(sols["exact"].x)[1], hp.split(sols["fd"].x)[1]
    np.testing.assert_allclose(Fe, Ff, rtol=0, atol=1e-6 * max(1.0, np.abs(Ff).max()))
    # the exact Hessian is one evaluation per Newton step, the forward-difference one D K + 1
    assert sols["exact"].grad_evals < sols["fd"].grad_evals


def test_bad_hessian_setting():
    with pytest.raises(ValueError, match="optimizer.hessian"):
        OptimizerSettings(hessian="bfgs")

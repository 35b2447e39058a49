"""Plant: free motion against the ranges of the paper's Figs. 2-3, partials against finite differences."""
from dataclasses import replace

import numpy as np
import pytest

from fpirhc.method.plant import (TABLE1_EXACT, TABLE1_FACTORS, CoupledVanDerPol, ThirdOrderOscillator, VanDerPol,
                          VanDerPolChain, VanDerPolParams, approximate_params, euler_step, free_motion)


def test_free_motion_decoupled_matches_design_ranges():
    # DESIGN.md 1: q1 in about [-6.5, 0], q1' [-5.5, 4.3], q2 [0, 4.9], q2' [-4.6, 5.8] (Figs. 2-3 axes)
    plant = CoupledVanDerPol(replace(TABLE1_EXACT, k12=0.0))
    t, Z, _ = free_motion(plant, T=8.0, dt=1e-3)
    assert t[-1] == pytest.approx(8.0)
    expected = {(0, 0): (-6.5, 0.0), (1, 0): (-5.5, 4.3), (0, 1): (0.0, 4.9), (1, 1): (-4.6, 5.8)}
    for (m, j), (lo, hi) in expected.items():
        assert Z[:, m, j].min() == pytest.approx(lo, abs=0.1)
        assert Z[:, m, j].max() == pytest.approx(hi, abs=0.1)


def test_free_motion_coupled_reaches_figure3_velocities():
    # DESIGN.md 1: with the coupling, q1' reaches about -9..-10 and q2' about 15-19
    t, Z, _ = free_motion(CoupledVanDerPol(TABLE1_EXACT), T=8.0)
    assert -10.5 < Z[:, 1, 0].min() < -8.5
    assert 15.0 < Z[:, 1, 1].max() < 19.5


def test_positive_L10_mirrors_q1():
    # the sign resolved in DESIGN.md 1: with L10 = +5 the q1 curve lies in [0, 6.5]
    p = replace(TABLE1_EXACT, L0=(5.0, 3.0), k12=0.0)
    _, Z, _ = free_motion(CoupledVanDerPol(p), T=8.0)
    assert Z[:, 0, 0].min() > -0.01 and Z[:, 0, 0].max() == pytest.approx(6.5, abs=0.1)


PLANTS = [
    CoupledVanDerPol(approximate_params(TABLE1_EXACT)),
    VanDerPol(),
    VanDerPolChain(VanDerPolParams(m=(1, 2, 1.5), k=(10, 15, 12), L0=(-5, 3, 11), b=(1.2, 1.3, 1.1), a=(.4, .5, .3))),
    ThirdOrderOscillator(),
]


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: type(p).__name__ + str(p.dof))
def test_partials_match_central_differences(plant):
    rng = np.random.default_rng(1)
    z = rng.normal(size=(5, plant.order, plant.dof))
    F = rng.normal(size=(5, plant.dof))
    dr_dz, dr_dF = plant.partials(z, F)
    h = 1e-6
    for m in range(plant.order):
        for k in range(plant.dof):
            dz = np.zeros_like(z)
            dz[:, m, k] = h
            fd = (plant.response(z + dz, F) - plant.response(z - dz, F)) / (2 * h)
            np.testing.assert_allclose(dr_dz[:, :, m, k], fd, rtol=1e-6, atol=1e-6)
    for k in range(plant.dof):
        dF = np.zeros_like(F)
        dF[:, k] = h
        fd = (plant.response(z, F + dF) - plant.response(z, F - dF)) / (2 * h)
        np.testing.assert_allclose(dr_dF[:, :, k], fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: type(p).__name__ + str(p.dof))
def test_force_inverts_response(plant):
    rng = np.random.default_rng(2)
    z = rng.normal(size=(plant.order, plant.dof))
    r = rng.normal(size=plant.dof)
    np.testing.assert_allclose(plant.response(z, plant.force(z, r)), r, rtol=1e-12, atol=1e-12)


def test_coupling_forces_are_reactions():
    # with k = b = 0 only the coupling acts: m1 q1'' + m2 q2'' = 0 (each other's reaction forces)
    p = VanDerPolParams(m=(1.0, 2.0), k=(0.0, 0.0), L0=(0.0, 0.0), b=(0.0, 0.0), a=(0.0, 0.0), k12=16.0)
    r = CoupledVanDerPol(p).response(np.array([[0.3, 9.1], [0.0, 0.0]]), np.zeros(2))
    assert abs(r[0]) > 1.0
    assert 1.0 * r[0] + 2.0 * r[1] == pytest.approx(0.0, abs=1e-12)


def test_approximate_params_table1():
    ap = approximate_params(TABLE1_EXACT)
    assert ap.m == pytest.approx((0.5, 2.4))
    assert ap.k == pytest.approx((12.0, 12.0))
    assert ap.L0 == pytest.approx((-6.5, 2.7))
    assert ap.a == pytest.approx((0.2, 0.6))
    assert ap.sigma == pytest.approx(1.44)
    assert ap.k12 == pytest.approx(17.6)
    assert ap.L12 == TABLE1_EXACT.L12
    assert TABLE1_FACTORS["L12"] == 1.0


def test_euler_step_is_the_chain_of_integrators():
    plant = CoupledVanDerPol()
    z = np.array([[0.1, 0.2], [0.3, -0.4]])
    F = np.array([1.0, -2.0])
    zn, r = euler_step(plant, z, F, 1e-3)
    np.testing.assert_allclose(zn[0], z[0] + 1e-3 * z[1])
    np.testing.assert_allclose(zn[1], z[1] + 1e-3 * plant.response(z, F))
    np.testing.assert_allclose(r, plant.response(z, F))


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="m must be positive"):
        VanDerPolParams(m=(0.0, 1.0))
    with pytest.raises(ValueError, match="entries"):
        VanDerPolParams(k=(1.0,))
    with pytest.raises(ValueError, match="dt > 0"):
        free_motion(VanDerPol(), T=1.0, dt=-1e-3)

"""Deformation: fixed points, and the sign convention on a scalar linear response."""
import numpy as np
import pytest

from fpirhc.method.deformation import Deformation, fixed_point, linear_map, tanh_map


@pytest.mark.parametrize("kind,D", [("tanh", 0.3), ("linear", 0.3), ("tanh", 0.1), ("linear", 0.7)])
def test_fixed_point_is_fixed(kind, D):
    d = Deformation(kind, A=1.0, D=D)
    assert d.F(d.x_star) == pytest.approx(d.x_star, abs=1e-14)


def test_fixed_point_values():
    # DESIGN.md 3: x* = 0.2595, F'(x*) = 0.397 for the tanh map; x* = 2D for the linear map
    d = Deformation("tanh", A=1e-3, D=0.3)
    assert d.x_star == pytest.approx(0.2595, abs=1e-4)
    h = 1e-7
    assert (d.F(d.x_star + h) - d.F(d.x_star - h)) / (2 * h) == pytest.approx(0.397, abs=1e-3)
    assert Deformation("linear", A=1.0, D=0.3).x_star == pytest.approx(0.6, abs=1e-12)
    # the optimisation step is bounded by atanh(1/2) - x* = 0.29
    assert np.linalg.norm(d.correction(np.full(24, 1e9))) == pytest.approx(np.arctanh(0.5) - d.x_star, rel=1e-6)


def test_fixed_point_solver_on_known_map():
    assert fixed_point(np.cos) == pytest.approx(0.7390851332151607, abs=1e-12)
    assert fixed_point(linear_map(0.25)) == pytest.approx(0.5)
    assert fixed_point(tanh_map(0.0)) == pytest.approx(0.0, abs=1e-12)


def iterate(deformation, slope, offset, r_des, steps):
    """Drive a scalar linear plant r = slope * u + offset to r_des with the deformation."""
    u = np.array([r_des])  # start at the desired value, as the controller does
    for _ in range(steps):
        r = slope * u + offset
        u = deformation.step(u, r - r_des)
    return abs(float(slope * u[0] + offset - r_des))


@pytest.mark.parametrize("kind,A", [("linear", 1.0), ("tanh", 0.5)])
@pytest.mark.parametrize("slope", [0.5, 1.2, 2.0])
def test_positive_A_converges_with_fpirhc_sign_and_diverges_as_printed(kind, A, slope):
    converging = Deformation(kind, A=A, D=0.3)  # sign -1: fpirhc
    printed = Deformation(kind, A=A, D=0.3, sign=+1.0)  # the paper's "+"
    start = abs(slope * 10.0 + 3.0 - 10.0)  # error of the first step (u = r_des)
    assert iterate(converging, slope, 3.0, 10.0, 400) < 1e-6 * start
    assert iterate(printed, slope, 3.0, 10.0, 400) > 10 * start


def test_zero_error_leaves_value_unchanged():
    d = Deformation("tanh", A=1e-3)
    u = np.array([1.0, -2.0])
    np.testing.assert_array_equal(d.step(u, np.zeros(2)), u)


def test_unknown_kind():
    with pytest.raises(ValueError, match="allowed: tanh, linear"):
        Deformation("cubic")

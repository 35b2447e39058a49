"""Kinematic block: binomial gains, and the error dynamics they impose."""
import numpy as np
import pytest

from fpirhc.method.kinematics import desired_response, pd_gains, pid_gains


def test_n2_gains_match_paper():
    L = 6.0
    # eq. 2 (PD): e'' + 2 L e' + L^2 e = 0; eq. 1 (PID): K_P = 3 L^2, K_I = L^3, K_D = 3 L
    np.testing.assert_allclose(pd_gains(2, L), [L ** 2, 2 * L])
    np.testing.assert_allclose(pid_gains(2, L), [L ** 3, 3 * L ** 2, 3 * L])


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_gains_are_coefficients_of_s_plus_lambda_power(n):
    L = 2.5
    # (s + L)^n = s^n + sum_m gain[m] s^m: numpy poly gives the coefficients, highest power first
    np.testing.assert_allclose(pd_gains(n, L), np.poly(np.full(n, -L))[1:][::-1], rtol=1e-12)
    np.testing.assert_allclose(pid_gains(n, L), np.poly(np.full(n + 1, -L))[1:][::-1], rtol=1e-12)


@pytest.mark.parametrize("pid", [False, True])
def test_exactly_realised_law_drives_error_to_zero_at_rate_lambda(pid):
    # a double integrator that realises q'' = q''_des exactly: e(t) must decay like (poly) exp(-L t)
    L, dt = 6.0, 1e-4
    q, v, e_int = 0.5, -1.0, 0.0
    for _ in range(int(3.0 / dt)):  # track q_track = 0
        errors = np.array([[0.0 - q], [0.0 - v]])
        a = desired_response(np.zeros(1), errors, L, pid, np.array([e_int]))[0]
        e_int += dt * (0.0 - q)
        q, v = q + dt * v, v + dt * a
    # 3 s = 18 time constants: a 1e-5 bound leaves room for the polynomial prefactor
    assert abs(q) < 1e-5 and abs(v) < 1e-4

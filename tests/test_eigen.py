"""The compiled eigenvalues of a symmetric matrix (method/_eigen_kernels.py) against known spectra and LAPACK.

The tolerance: Householder reduction and QL with the absolute deflation are backward stable, so each computed
eigenvalue is within ``c n eps ||A||_2`` of the matrix's (Weyl); forming ``A = Q diag(lambda) Q^T`` in floating
point adds the same order. ``c = 8`` leaves room over the ~0.4 measured on random matrices.
"""
import numpy as np
import pytest

from fpirhc.method._eigen_kernels import gram_eigenvalues, symmetric_eigenvalues
from fpirhc.method.jacobian import jtj_eigenvalues

EPS = np.finfo(float).eps


def _with_spectrum(lam, seed):
    n = lam.size
    Q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(n, n)))
    return np.ascontiguousarray((Q * lam) @ Q.T)


def _bound(lam):
    return 8 * lam.size * EPS * np.abs(lam).max()


SPECTRA = {
    "random": lambda n, rng: rng.normal(size=n),
    "repeated": lambda n, rng: np.repeat(rng.normal(size=max(1, n // 3)), 3)[:n],
    "graded": lambda n, rng: np.logspace(-14, 0, n),
    "rank-deficient PSD": lambda n, rng: np.concatenate([np.zeros(n // 2), rng.uniform(1, 10, n - n // 2)]),
    "clustered": lambda n, rng: 1.0 + 1e-9 * rng.normal(size=n),
}


@pytest.mark.parametrize("n", [1, 2, 3, 5, 24, 60])
@pytest.mark.parametrize("kind", sorted(SPECTRA))
def test_known_spectrum(kind, n):
    rng = np.random.default_rng(n)
    lam = np.sort(SPECTRA[kind](n, rng))
    A = _with_spectrum(lam, n + 1)
    got = symmetric_eigenvalues(A)
    assert np.all(np.diff(got) >= 0)
    assert np.abs(got - lam).max() <= _bound(lam)
    assert np.abs(got - np.linalg.eigvalsh(A)).max() <= _bound(lam)


def test_diagonal_and_zero_matrices_are_exact():
    d = np.array([3.0, -1.0, 2.5, 0.0, 1e-300, -7.0])
    np.testing.assert_array_equal(symmetric_eigenvalues(np.diag(d)), np.sort(d))
    np.testing.assert_array_equal(symmetric_eigenvalues(np.zeros((4, 4))), np.zeros(4))


def test_scaling_by_powers_of_two_is_exact_and_does_not_overflow():
    """The matrix is scaled by a power of two before the rotations: 2^600 A (whose squares overflow) and
    2^-600 A give A's eigenvalues times 2^+-600, bit for bit."""
    A = _with_spectrum(np.linspace(-2.0, 5.0, 12), 3)
    base = symmetric_eigenvalues(A)
    for k in (600, -600):
        np.testing.assert_array_equal(symmetric_eigenvalues(A * 2.0 ** k), base * 2.0 ** k)


def test_only_the_lower_triangle_is_read_and_the_input_is_kept():
    A = _with_spectrum(np.arange(1.0, 7.0), 4)
    lam = symmetric_eigenvalues(A)
    B = np.tril(A) + np.triu(np.full_like(A, np.nan), 1)
    kept = B.copy()
    np.testing.assert_array_equal(symmetric_eigenvalues(B), lam)
    np.testing.assert_array_equal(B, kept)


def test_gram_eigenvalues_of_a_horizon_jacobian():
    """The record of a fig9 horizon: J^T J's eigenvalues within the bound of LAPACK's (they span ~17 decades
    above the round-off floor, whose values neither solver resolves), all nan when J is not finite."""
    from fig9_horizon import fig9_problem

    hp = fig9_problem()
    J, _ = hp.jacobian(hp.initial_guess() + 1e-3, mode="full")
    ref = np.linalg.eigvalsh(J.T @ J)
    for got in (gram_eigenvalues(J), jtj_eigenvalues(J)):
        assert np.abs(got - ref).max() <= _bound(ref)
        assert got[-1] / ref[-1] == pytest.approx(1.0, rel=1e-12)
    J[3, 4] = np.inf
    assert np.all(np.isnan(gram_eigenvalues(J)))

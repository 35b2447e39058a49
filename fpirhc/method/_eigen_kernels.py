"""The eigenvalues of J^T J, the spectrum the paper records for each horizon, compiled.

numba's ``np.linalg.eigvalsh`` (LAPACK's dsyevd) reduces a small matrix with one level-2 BLAS call per
column, each with its own call overhead, and then resolves every eigenvalue to relative accuracy. On fig9's
24 x 24 J^T J it took ~15 us, an eighth of a whole horizon. Here:

- Householder tridiagonalisation (Golub & Van Loan, Algorithm 8.3.1), in loops, ~3 us at n = 24;
- the implicit QL iteration with Wilkinson's shift, eigenvalues only (Numerical Recipes' ``tqli``), with the
  absolute deflation ``|e_m| <= eps ||T||_inf``.

Why the absolute deflation: the reduction already perturbs the eigenvalues by a few ``n eps ||A||``, and
neglecting one such ``e_m`` moves them by at most ``|e_m|`` (Weyl). So every eigenvalue is within a small
multiple of ``n eps ||A||`` of A's, the bound LAPACK's result has too. The eigenvalues below that bound,
which J^T J's own round-off sets, are not iterated to a relative accuracy they do not have.

The matrix is first scaled by a power of two (exact), so that no square in the rotations overflows. If the
iteration does not converge (30 sweeps per eigenvalue), LAPACK's solver gives the result.
"""
from __future__ import annotations

import math

import numpy as np

from ._compile import jit

__all__ = ["tridiagonalise", "tridiagonal_eigenvalues", "symmetric_eigenvalues", "gram_eigenvalues"]

_EPS = 2.220446049250313e-16


@jit
def tridiagonalise(A, d, e, v, p):
    """Reduce the symmetric ``A`` (n, n; its lower triangle is read and overwritten) to the tridiagonal matrix
    with diagonal ``d`` (n,) and off-diagonal ``e[:n-1]``, by n - 2 Householder reflections. ``v``, ``p``:
    scratch vectors of length n."""
    n = A.shape[0]
    for k in range(n - 2):
        m = n - k - 1  # x = A[k+1:, k]: reflect it onto alpha e_1
        s = 0.0
        for i in range(m):
            v[i] = A[k + 1 + i, k]
            s += v[i] * v[i]
        d[k] = A[k, k]
        if s == 0.0:
            e[k] = 0.0
            continue
        alpha = -math.sqrt(s) if v[0] > 0.0 else math.sqrt(s)
        e[k] = alpha
        vv = s - v[0] * v[0]
        v[0] -= alpha
        vv += v[0] * v[0]
        beta = 2.0 / vv
        # A22 <- (I - beta v v^T) A22 (I - beta v v^T) = A22 - v w^T - w v^T, with p = beta A22 v and
        # w = p - (beta v^T p / 2) v; A22 symmetric, read and written through its lower triangle
        for i in range(m):
            p[i] = 0.0
        for i in range(m):
            row = k + 1 + i
            acc = 0.0
            vi = v[i]
            for j in range(i):
                a = A[row, k + 1 + j]
                acc += a * v[j]
                p[j] += a * vi
            p[i] += acc + A[row, row] * vi
        half = 0.0
        for i in range(m):
            p[i] *= beta
            half += v[i] * p[i]
        half *= 0.5 * beta
        for i in range(m):
            p[i] -= half * v[i]
        for i in range(m):
            row = k + 1 + i
            vi, wi = v[i], p[i]
            for j in range(i + 1):
                A[row, k + 1 + j] -= vi * p[j] + wi * v[j]
    if n >= 2:
        d[n - 2] = A[n - 2, n - 2]
        e[n - 2] = A[n - 1, n - 2]
    d[n - 1] = A[n - 1, n - 1]


@jit
def tridiagonal_eigenvalues(d, e):
    """The eigenvalues of the symmetric tridiagonal matrix (d, e[:n-1]) into d, ascending, by the implicit QL
    iteration with Wilkinson's shift; e is destroyed. An off-diagonal entry counts as zero once it is at most
    eps ||T||_inf (see the module docstring). False if an eigenvalue took more than 30 iterations."""
    n = d.size
    if n == 0:
        return True
    e[n - 1] = 0.0
    tnorm = 0.0
    for i in range(n):
        tnorm = max(tnorm, abs(d[i]) + abs(e[i]) + (abs(e[i - 1]) if i > 0 else 0.0))
    small = _EPS * tnorm
    for l in range(n):
        it = 0
        while True:
            m = l
            while m < n - 1 and abs(e[m]) > small:
                m += 1
            if m == l:
                break
            it += 1
            if it > 30:
                return False
            g = (d[l + 1] - d[l]) / (2.0 * e[l])
            r = math.sqrt(g * g + 1.0)
            g = d[m] - d[l] + e[l] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            split = False
            for i in range(m - 1, l - 1, -1):
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)
                e[i + 1] = r
                if r == 0.0:  # the rotation vanished: the matrix splits here, start again from l
                    d[i + 1] -= p
                    e[m] = 0.0
                    split = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
            if split:
                continue
            d[l] -= p
            e[l] = g
            e[m] = 0.0
    d.sort()
    return True


@jit
def _eigenvalues_in_place(T, big):
    """The eigenvalues of the symmetric T (lower triangle; ``big`` its largest |entry|, finite and > 0),
    ascending; T is overwritten. None if the iteration did not converge."""
    n = T.shape[0]
    exponent = math.frexp(big)[1]
    down, up = math.ldexp(1.0, -exponent), math.ldexp(1.0, exponent)  # powers of two: exact scalings
    for i in range(n):
        for j in range(i + 1):
            T[i, j] *= down
    out, e, v, p = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    tridiagonalise(T, out, e, v, p)
    if not tridiagonal_eigenvalues(out, e):
        return None
    for i in range(n):
        out[i] *= up
    return out


@jit
def _largest(A):
    """max |A_ij| over the lower triangle; inf if an entry there is not finite."""
    big = 0.0
    for i in range(A.shape[0]):
        for j in range(i + 1):
            a = abs(A[i, j])
            if not a < np.inf:
                return np.inf
            big = max(big, a)
    return big


@jit
def symmetric_eigenvalues(A):
    """The eigenvalues of the symmetric matrix A (n, n; its lower triangle is read), ascending, as a new array;
    A is not changed."""
    n = A.shape[0]
    big = _largest(A)
    if big == 0.0:
        return np.zeros(n)
    if big < np.inf:
        out = _eigenvalues_in_place(A.copy(), big)
        if out is not None:
            return out
    return np.linalg.eigvalsh(A)


@jit
def gram_eigenvalues(J):
    """The eigenvalues of J^T J, ascending (tiny negatives are round-off); all nan when J^T J is not finite (an
    overflowing iterate has no spectrum to record)."""
    JtJ = J.T @ J
    n = JtJ.shape[0]
    big = _largest(JtJ)  # J^T J is symmetric: its lower triangle has every value
    if not big < np.inf:
        return np.full(n, np.nan)
    if big == 0.0:
        return np.zeros(n)
    out = _eigenvalues_in_place(JtJ, big)
    return np.linalg.eigvalsh(J.T @ J) if out is None else out

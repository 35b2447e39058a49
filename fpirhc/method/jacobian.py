"""The Jacobian J = grad grad Psi by forward differences, and the spectrum of J^T J.

The paper estimates J "by separately increasing the components of x with dx = 1e-10". Two modes give
the same entries:

- ``full``: one perturbed copy of x per column (nx gradient evaluations, done as one batched call);
- ``coloured``: J is block-banded in time (a variable at time index p reaches gradient entries within
  +-n of p, n the plant order), so variables whose time indices differ by a multiple of 2n+1 are
  perturbed together. The number of gradient evaluations, 3 D min(K, 2n+1), does not grow with N.

The step actually taken is ``(x + dx) - x`` as represented in floating point, not ``dx`` itself; where dx
is below the resolution of x (|x| above about 1e6 for the paper's dx = 1e-10) it is the smallest step that
changes x (the paper's step does not exist there). The
differences themselves are computed by the compiled kernel behind :meth:`fpirhc.method.horizon.HorizonProblem.jacobian`;
this module says which variables are perturbed together.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ._compile import Kernel, as_c
from ._eigen_kernels import gram_eigenvalues
from .settings import JACOBIAN_MODES

__all__ = ["JACOBIAN_MODES", "coloring", "coloured_columns", "jtj_eigenvalues"]

_gram_eigenvalues = Kernel(gram_eigenvalues)

@lru_cache(maxsize=64)
def coloring(D: int, K: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Colour of each of the 3 D K variables and the sparsity pattern (nx, nx) of J.

    Variable m has time index ``idx[m]`` in its block (0..K-1); J[r, m] can be non-zero only if
    ``|idx[r] - idx[m]| <= n``.
    """
    idx = np.tile(np.arange(K), 3 * D)
    group = np.repeat(np.arange(3 * D), K)
    width = 2 * n + 1
    colour = np.unique(group * width + idx % width, return_inverse=True)[1]  # compact: 3 D min(K, 2n+1)
    pattern = np.abs(idx[:, None] - idx[None, :]) <= n
    colour.flags.writeable = False  # cached: shared by every call
    pattern.flags.writeable = False
    return colour, pattern


@lru_cache(maxsize=64)
def coloured_columns(D: int, K: int, n: int, mode: str = "auto") -> tuple[np.ndarray, np.ndarray, int]:
    """(colour, pattern, number of groups) of the perturbations for ``mode``, as the compiled Jacobian takes them.

    ``full``: one group per variable (colour = identity, every entry computed); ``coloured``: the groups of
    :func:`coloring`; ``auto``: whichever needs fewer gradient evaluations.
    """
    if mode not in JACOBIAN_MODES:
        raise ValueError(f"unknown jacobian mode {mode!r}; allowed: {', '.join(JACOBIAN_MODES)}")
    nx = 3 * D * K
    colour, pattern = coloring(D, K, n)
    ncol = int(colour.max()) + 1
    if mode in ("full", "exact") or (mode == "auto" and ncol >= nx):  # exact: not read
        return np.arange(nx), np.ones((nx, nx), dtype=np.bool_), nx
    return np.array(colour, dtype=np.int64), np.array(pattern, dtype=np.bool_), ncol  # writable: one kernel type


def jtj_eigenvalues(J) -> np.ndarray:
    """Eigenvalues of J^T J in ascending order (tiny negatives are round-off); all nan when J is not finite (an
    overflowing iterate has no spectrum to record). The compiled solvers' record
    (:func:`fpirhc.method._eigen_kernels.gram_eigenvalues`), for a J computed outside them (IPOPT's)."""
    return _gram_eigenvalues(as_c(J))

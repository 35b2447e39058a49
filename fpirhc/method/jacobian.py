"""The Jacobian J = grad grad Psi by forward differences, and the spectrum of J^T J.

The paper estimates J "by separately increasing the components of x with dx = 1e-10". Two modes give
the same entries:

- ``full``: one perturbed copy of x per column (nx gradient evaluations, done as one batched call);
- ``coloured``: J is block-banded in time (a variable at time index p reaches gradient entries within
  +-n of p, n the plant order), so variables whose time indices differ by a multiple of 2n+1 are
  perturbed together. The number of gradient evaluations, 3 D min(K, 2n+1), does not grow with N.

The step actually taken is ``(x + dx) - x`` as represented in floating point, not ``dx`` itself.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["JACOBIAN_MODES", "forward_difference", "coloring", "jtj_eigenvalues"]

JACOBIAN_MODES = ("full", "coloured", "auto")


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


def forward_difference(grad, x, dx: float = 1e-10, mode: str = "full", structure=None):
    """Forward-difference Jacobian of ``grad`` at ``x``.

    Parameters
    ----------
    grad : callable
        Vectorised gradient, (..., nx) -> (..., nx).
    x : array (nx,)
    dx : float
        Nominal step (paper: 1e-10).
    mode : {'full', 'coloured', 'auto'}
        ``auto`` picks whichever needs fewer gradient evaluations.
    structure : (D, K, n), optional
        Needed for ``coloured``/``auto``.

    The base gradient ``grad(x)`` is evaluated in the same batched call as the perturbed ones, so that
    every row goes through the same floating-point path (a separately computed ``grad(x)`` can differ in
    the last bits, which /dx turns into O(1) noise).

    Returns
    -------
    J : array (nx, nx), ``J[r, m] = d grad_r / d x_m``
    evaluations : int, gradient evaluations used (rows of the batch)
    """
    x = np.asarray(x, float)
    nx = x.size
    if mode not in JACOBIAN_MODES:
        raise ValueError(f"unknown jacobian mode {mode!r}; allowed: {', '.join(JACOBIAN_MODES)}")
    h = (x + dx) - x
    if mode != "full":
        if structure is None:
            raise ValueError("coloured Jacobian needs structure=(D, K, n)")
        colour, pattern = coloring(*structure)
        ncol = int(colour.max()) + 1
        if mode == "auto" and ncol >= nx:
            mode = "full"
    if mode == "full":
        X = np.concatenate([x[None], x + np.diag(h)])
        G = grad(X)
        return ((G[1:] - G[0]) / h[:, None]).T, nx
    X = np.broadcast_to(x, (ncol + 1, nx)).copy()
    X[1 + colour, np.arange(nx)] = x + h
    G = grad(X)
    J = np.where(pattern, ((G[1 + colour] - G[0]) / h[:, None]).T, 0.0)
    return J, ncol


def jtj_eigenvalues(J) -> np.ndarray:
    """Eigenvalues of J^T J in ascending order (symmetric solver; tiny negatives are round-off)."""
    return np.linalg.eigvalsh(J.T @ J)

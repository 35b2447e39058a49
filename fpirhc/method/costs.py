"""The log-tamed power-law costs of the horizon (paper Sec. 3).

``phi(e) = w log(1 + M |e/A|^alpha)`` (tamed) or ``w |e/A|^alpha`` (taming off). The same
function, with its own (A, alpha, w), is the tracking cost C at the inner points, the terminal
cost T at the last point and the force penalty P = B_u phi(F).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ._compile import as_c, ipow, jit, jit_inline

__all__ = ["PowerCost", "HorizonCosts", "cost_value", "cost_derivative"]


@jit_inline
def cost_value(e, cm, k):
    """``w log(1 + M |e/A|^alpha)`` (or ``w |e/A|^alpha`` untamed) with ``cm[k] = [A, alpha, M, w, tamed]``.

    The cost is read from its row of the matrix ``cm`` in place: a row taken as an array (``cm[k]``) is a view,
    whose reference count numba updates atomically (twice) at every call."""
    u = ipow(abs(e) / cm[k, 0], cm[k, 1])
    if cm[k, 4] != 0.0:
        return cm[k, 3] * math.log1p(cm[k, 2] * u)
    return cm[k, 3] * u


@jit_inline
def cost_derivative(e, cm, k):
    """d/de of :func:`cost_value`."""
    u = abs(e) / cm[k, 0]
    um1 = ipow(u, cm[k, 1] - 1.0)
    d = cm[k, 1] * um1 * np.sign(e) / cm[k, 0]
    if cm[k, 4] != 0.0:
        d = d * cm[k, 2] / (1.0 + cm[k, 2] * um1 * u)
    return cm[k, 3] * d


@jit
def _apply(fn_value, E, cm, out):
    for i in range(E.size):
        out[i] = cost_value(E[i], cm, 0) if fn_value else cost_derivative(E[i], cm, 0)


@dataclass(frozen=True)
class PowerCost:
    """One cost term ``w log(1 + M |e/A|^alpha)``, or ``w |e/A|^alpha`` with ``tamed=False``."""

    A: float
    """Scale: the penalty is small for |e| < A and grows sharply beyond (for alpha > 1)."""
    alpha: float
    """Sharpness exponent, >= 1 (the derivative is singular at 0 below that)."""
    M: float = 0.1
    """Taming parameter inside the log (M > 0)."""
    weight: float = 1.0
    """Multiplier in front (B_u for the force penalty, 1 for C and T)."""
    tamed: bool = True
    """False: the bare power law, as in the paper's 'taming removed' run of Fig. 4."""

    def __post_init__(self):
        if not self.A > 0:
            raise ValueError(f"cost scale A must be > 0, got {self.A}")
        if not self.alpha >= 1:
            raise ValueError(f"cost exponent alpha must be >= 1, got {self.alpha}")
        if self.tamed and not self.M > 0:
            raise ValueError(f"taming parameter M must be > 0, got {self.M}")

    @cached_property
    def row(self) -> np.ndarray:
        """``[A, alpha, M, weight, tamed]``: the form the compiled cost functions take."""
        return as_c([self.A, self.alpha, self.M, self.weight, float(self.tamed)])

    def _map(self, e, value: bool):
        e = np.asarray(e, float)
        out = np.empty(e.size)
        _apply(value, as_c(e.ravel()), as_c(self.row[None, :]), out)
        return out.reshape(e.shape) if e.ndim else float(out[0])

    def value(self, e):
        """The cost at e (any shape)."""
        return self._map(e, True)

    def derivative(self, e):
        """Its derivative at e."""
        return self._map(e, False)


@dataclass(frozen=True)
class HorizonCosts:
    """C (inner points), T (terminal point) and P (forces) of one horizon."""

    C: PowerCost
    T: PowerCost
    P: PowerCost

    @cached_property
    def matrix(self) -> np.ndarray:
        """Rows C, T, P of :attr:`PowerCost.row`: the costs as the compiled horizon kernels take them."""
        return as_c(np.stack([self.C.row, self.T.row, self.P.row]))

    @classmethod
    def from_params(cls, A_c, alpha_c, A_t, alpha_t, A_f, alpha_f, B_u, M, tamed=True) -> "HorizonCosts":
        """Build from the paper's symbols (A_C, alpha_C, A_T, alpha_T, A_F, alpha_F, B_u, M)."""
        return cls(C=PowerCost(A_c, alpha_c, M, 1.0, tamed),
                   T=PowerCost(A_t, alpha_t, M, 1.0, tamed),
                   P=PowerCost(A_f, alpha_f, M, B_u, tamed))

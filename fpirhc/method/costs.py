"""The log-tamed power-law costs of the horizon (paper Sec. 3).

``phi(e) = w log(1 + M |e/A|^alpha)`` (tamed) or ``w |e/A|^alpha`` (taming off). The same
function, with its own (A, alpha, w), is the tracking cost C at the inner points, the terminal
cost T at the last point and the force penalty P = B_u phi(F).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PowerCost", "HorizonCosts"]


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

    def value(self, e):
        p = np.abs(np.asarray(e) / self.A) ** self.alpha
        return self.weight * (np.log1p(self.M * p) if self.tamed else p)

    def derivative(self, e):
        e = np.asarray(e)
        u = np.abs(e) / self.A
        d = self.alpha * u ** (self.alpha - 1.0) * np.sign(e) / self.A
        if self.tamed:
            d = d * self.M / (1.0 + self.M * u ** self.alpha)
        return self.weight * d


@dataclass(frozen=True)
class HorizonCosts:
    """C (inner points), T (terminal point) and P (forces) of one horizon."""

    C: PowerCost
    T: PowerCost
    P: PowerCost

    @classmethod
    def from_params(cls, A_c, alpha_c, A_t, alpha_t, A_f, alpha_f, B_u, M, tamed=True) -> "HorizonCosts":
        """Build from the paper's symbols (A_C, alpha_C, A_T, alpha_T, A_F, alpha_F, B_u, M)."""
        return cls(C=PowerCost(A_c, alpha_c, M, 1.0, tamed),
                   T=PowerCost(A_t, alpha_t, M, 1.0, tamed),
                   P=PowerCost(A_f, alpha_f, M, B_u, tamed))

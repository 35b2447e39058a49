"""Dineva's fixed-point transformation (the "Adaptive Deformation" block of Fig. 1).

For a response error ``h`` (response minus desired) and a contractive scalar function F with fixed
point ``x* = F(x*)``::

    u_next = u - [F(x* + A |h|) - x*] * h / (|h| + eps)

Sign convention. The paper prints ``+`` in front of the correction with positive A. Linearised around
the solution, a response of positive slope f' gives ``u - u* -> (1 + A F'(x*) f') (u - u*)``, which
diverges for any positive A. fpirhc keeps the paper's positive A values and puts the minus in the
formula (DESIGN.md section 3); ``sign=+1`` restores the printed form for experiments.

Two scalar functions are used: ``atanh(tanh(x + D) / 2)`` for the horizon optimisation
(A = 1e-3, D = 0.3) and the linear ``x / 2 + D`` for adaptive tracking (A = 1, D = 0.3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["EPS", "fixed_point", "tanh_map", "linear_map", "SCALAR_MAPS", "Deformation"]

EPS = 1e-10
"""Keeps h / (|h| + eps) finite at h = 0 (paper: 1e-10)."""


def fixed_point(F: Callable[[float], float], x0: float = 0.0, tol: float = 1e-15, maxiter: int = 10_000) -> float:
    """The fixed point of a contractive scalar map by Banach iteration ``x <- F(x)``."""
    x = float(x0)
    for _ in range(maxiter):
        xn = float(F(x))
        if abs(xn - x) <= tol * max(1.0, abs(xn)):
            return xn
        x = xn
    raise RuntimeError(f"fixed-point iteration did not converge in {maxiter} steps (last {x!r})")


def tanh_map(D: float = 0.3) -> Callable:
    """F(x) = atanh(tanh(x + D) / 2): contractive (0 < F' <= 1/2), |F| < atanh(1/2)."""
    return lambda x: math.atanh(math.tanh(x + D) / 2.0)


def linear_map(D: float = 0.3) -> Callable:
    """F(x) = x / 2 + D: linear, fixed point 2 D."""
    return lambda x: x / 2.0 + D


SCALAR_MAPS = {"tanh": tanh_map, "linear": linear_map}


@dataclass
class Deformation:
    """The transformation u -> u - [F(x* + A |h|) - x*] h / (|h| + eps) with its fixed point precomputed."""

    kind: str = "tanh"
    """Scalar function: 'tanh' (atanh(tanh(x + D)/2)) or 'linear' (x/2 + D)."""
    A: float = 1e-3
    """Gain on |h| (paper: 1e-3 in the optimisation, 1.0 in tracking)."""
    D: float = 0.3
    """Offset D_ad of the scalar function (paper: 0.3)."""
    eps: float = EPS
    """Regulariser of the unit vector."""
    sign: float = -1.0
    """-1: fpirhc's convergent form; +1: the sign as printed in the paper."""
    x_star: float = field(init=False)
    """Fixed point of the scalar function, computed."""

    def __post_init__(self):
        if self.kind not in SCALAR_MAPS:
            raise ValueError(f"unknown deformation function {self.kind!r}; allowed: {', '.join(SCALAR_MAPS)}")
        self.F = SCALAR_MAPS[self.kind](self.D)
        self.x_star = fixed_point(self.F)

    def correction(self, h) -> np.ndarray:
        """``[F(x* + A |h|) - x*] h / (|h| + eps)`` with |h| the Euclidean norm of h."""
        h = np.asarray(h, float)
        hr = h.ravel()
        nh = math.sqrt(float(hr @ hr))
        return ((self.F(self.x_star + self.A * nh) - self.x_star) / (nh + self.eps)) * h

    def step(self, u, h):
        """The next deformed value given the current one ``u`` and response error ``h``."""
        return np.asarray(u, float) + self.sign * self.correction(h)

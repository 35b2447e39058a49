"""Dineva's fixed-point transformation (the "Adaptive Deformation" block of Fig. 1).

For a response error ``h`` (response minus desired) and a contractive scalar function F with fixed
point ``x* = F(x*)``::

    u_next = u - [F(x* + A |h|) - x*] * h / (|h| + eps)

Sign convention. The paper prints ``+`` in front of the correction with positive A. Linearised around
the solution, a response of positive slope f' gives ``u - u* -> (1 + A F'(x*) f') (u - u*)``, which
diverges for any positive A. fpirhc keeps the paper's positive A values and puts the minus in the
formula (docs/DESIGN.md, section 2); ``sign=+1`` restores the printed form for experiments.

Two scalar functions are used: ``atanh(tanh(x + D) / 2)`` for the horizon optimisation
(A = 1e-3, D = 0.3) and the linear ``x / 2 + D`` for adaptive tracking (A = 1, D = 0.3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ._compile import jit

__all__ = ["EPS", "fixed_point", "tanh_map", "linear_map", "SCALAR_MAPS", "KIND_CODES", "Deformation",
           "scalar_map", "step_scale"]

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


KIND_CODES = {"tanh": 0, "linear": 1}
"""The scalar functions by name, as the compiled code numbers them."""


@jit
def scalar_map(kind, D, x):
    """The contractive scalar function: kind 0 ``atanh(tanh(x + D) / 2)``, kind 1 ``x / 2 + D``."""
    if kind == 0:
        return math.atanh(math.tanh(x + D) / 2.0)
    return x / 2.0 + D


@jit
def step_scale(kind, A, D, x_star, eps, nh):
    """``[F(x* + A |h|) - x*] / (|h| + eps)`` for ``|h| = nh``: the deformation moves u by this times h."""
    return (scalar_map(kind, D, x_star + A * nh) - x_star) / (nh + eps)


def tanh_map(D: float = 0.3) -> Callable:
    """F(x) = atanh(tanh(x + D) / 2): contractive (0 < F' <= 1/2), |F| < atanh(1/2)."""
    return lambda x: scalar_map(0, D, x)


def linear_map(D: float = 0.3) -> Callable:
    """F(x) = x / 2 + D: linear, fixed point 2 D."""
    return lambda x: scalar_map(1, D, x)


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
    code: int = field(init=False)
    """The scalar function's number in the compiled code (:data:`KIND_CODES`)."""

    def __post_init__(self):
        if self.kind not in SCALAR_MAPS:
            raise ValueError(f"unknown deformation function {self.kind!r}; allowed: {', '.join(SCALAR_MAPS)}")
        self.F = SCALAR_MAPS[self.kind](self.D)
        self.code = KIND_CODES[self.kind]
        self.x_star = fixed_point(self.F)

    def correction(self, h) -> np.ndarray:
        """``[F(x* + A |h|) - x*] h / (|h| + eps)`` with |h| the Euclidean norm of h."""
        h = np.asarray(h, float)
        hr = h.ravel()
        nh = math.sqrt(float(hr @ hr))
        return step_scale(self.code, self.A, self.D, self.x_star, self.eps, nh) * h

    def step(self, u, h):
        """The next deformed value given the current one ``u`` and response error ``h``."""
        return np.asarray(u, float) + self.sign * self.correction(h)

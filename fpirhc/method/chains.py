"""Chains of D oscillators built from the paper's two, and their third-order version (beyond the paper).

The rule (docs/DESIGN.md, "Chains and orders"): the paper's pair (Table 1) is the *pattern*; oscillator j of a
chain of D takes the parameters of the pattern's oscillator ``j mod B`` (B = 2: masses 1, 2, springs 10, 15,
...), is coupled to its neighbours by the paper's power-law spring (k12, sigma, L12), and sits in block
``j // B``, shifted by ``s`` per block, where ``s = L0[B-1] - L0[0] + L12`` (16 m for Table 1): the rest
position of the first oscillator of the next block is L12 beyond the last of this one, so every coupling spring
is relaxed at the uncoupled rest, as the paper's is (L12 = L20 - L10). Its free motion from rest at the
blocks' origins (``q_j = s (j // B)``, the paper's q = 0 for D <= B) is the nominal: each block starts where
the paper's pair starts, relative to its own rest positions.

The approximate model applies Table 1's factors to each oscillator's pattern values (the rest positions in
their block's frame: ``factor_L0 * L0[j mod B] + s (j // B)``, so the model error of every block is the
paper's, not one growing with the distance from the origin). With D = B the chain is the paper's plant, the
same parameter vector, so the same numbers bit for bit.

The third-order version lags the chain's acceleration by ``tau``: ``tau q''' + q'' = a(q, q', F)``
(:func:`fpirhc.method._plant_functions.lagged_chain_function`); tau -> 0 is the order-2 chain.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._compile import as_c
from ._plant_functions import lagged_chain_function, lagged_chain_second
from .plant import TABLE1_EXACT, TABLE1_FACTORS, Plant, VanDerPolChain, VanDerPolParams

__all__ = ["MAX_DOF", "block_shift", "chain_params", "chain_start", "LaggedChainParams", "ThirdOrderChain",
           "chain_plants"]

MAX_DOF = 32
"""The largest chain a configuration may ask for (``plant.dof``)."""


def block_shift(pattern: VanDerPolParams) -> float:
    """s = L0[B-1] - L0[0] + L12: the shift of one block of the pattern to the next (16 m for Table 1)."""
    return float(pattern.L0[-1] - pattern.L0[0] + pattern.L12)


def chain_params(D: int, pattern: VanDerPolParams = TABLE1_EXACT, factors: dict | None = None) -> VanDerPolParams:
    """The chain of D oscillators from ``pattern`` by the module's rule; with ``factors`` (a dict like
    :data:`fpirhc.method.plant.TABLE1_FACTORS`, lists repeated over the pattern), its approximate model."""
    D, B = int(D), pattern.dof
    if D < 1:
        raise ValueError(f"a chain needs D >= 1 oscillators, got {D}")
    f = {} if factors is None else factors
    idx, block = np.arange(D) % B, np.arange(D) // B
    s = block_shift(pattern)

    def entry(name):  # pattern value times factor of oscillator j mod B
        fac = np.atleast_1d(np.asarray(f.get(name, 1.0), float))
        return np.asarray(getattr(pattern, name), float)[idx] * (fac[0] if fac.size == 1 else fac[idx])

    m, k, b, a = (tuple(float(x) for x in entry(n)) for n in ("m", "k", "b", "a"))
    L0 = tuple(float(x) for x in entry("L0") + s * block)
    return VanDerPolParams(m=m, k=k, L0=L0, b=b, a=a, sigma=float(pattern.sigma * f.get("sigma", 1.0)),
                           k12=float(pattern.k12 * f.get("k12", 1.0)) if D > 1 else 0.0,
                           L12=float(pattern.L12 * f.get("L12", 1.0)))


def chain_start(D: int, pattern: VanDerPolParams = TABLE1_EXACT) -> np.ndarray:
    """The nominal's initial positions (D,): each block at its origin, ``q_j = s (j // B)`` (0 for D <= B)."""
    return block_shift(pattern) * (np.arange(int(D)) // pattern.dof).astype(float)


@dataclass(frozen=True)
class LaggedChainParams:
    """Parameters of the third-order chain: the order-2 chain's and the lag ``tau`` [s] of its acceleration."""

    chain: VanDerPolParams
    tau: float = 0.05

    def __post_init__(self):
        if not self.tau > 0:
            raise ValueError(f"LaggedChainParams.tau must be > 0, got {self.tau}")

    @property
    def dof(self) -> int:
        return self.chain.dof


class ThirdOrderChain(Plant):
    """D van der Pol oscillators in a chain whose accelerations lag by tau: ``tau q''' + q'' = a(q, q', F)``."""

    order = 3
    function = lagged_chain_function
    second = lagged_chain_second

    def __init__(self, params: LaggedChainParams):
        self.params = params
        self.dof = params.dof
        self.p = as_c(np.concatenate([VanDerPolChain(params.chain).p, [params.tau]]))

    def __repr__(self):
        return f"{type(self).__name__}({self.params})"


def chain_plants(D: int, order: int = 2, pattern: VanDerPolParams = TABLE1_EXACT, factors: dict | None = TABLE1_FACTORS,
                 tau: float = 0.05, factor_tau: float = 1.0, model_error: bool = True):
    """(exact, model, z0) of a chain of D: the plants of ``order`` 2 or 3 and the nominal's initial state (order, D)."""
    exact = chain_params(D, pattern)
    model = chain_params(D, pattern, factors) if model_error else exact
    if order == 2:
        plants = VanDerPolChain(exact), VanDerPolChain(model)
    elif order == 3:
        plants = (ThirdOrderChain(LaggedChainParams(exact, tau)),
                  ThirdOrderChain(LaggedChainParams(model, tau * (factor_tau if model_error else 1.0))))
    else:
        raise ValueError(f"chain order must be 2 or 3, got {order}")
    z0 = np.zeros((order, int(D)))
    z0[0] = chain_start(D, pattern)
    return plants[0], plants[1], z0

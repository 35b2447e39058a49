"""Plants: the controlled system and its approximate model (paper Sec. 2, eq. 9, Table 1).

A plant of ``dof`` degrees of freedom and order ``order`` (n) has the state ``z = [q, q', ..., q^(n-1)]``
(an array of shape ``(n, D)``) and a response ``r = q^(n) = f(z, F)``. Each plant class supplies its
dynamics once, as a compiled *plant function* (:data:`fpirhc.method._compile.PLANT_SIGNATURE`; the package's
are in :mod:`fpirhc.method._plant_functions`) that
writes ``r``, ``dr/dz`` (D, n, D) and ``dr/dF`` (D, D), plus its parameter vector ``p``. Every loop of
the method (horizon, step rules, tracking, free motion) is written once, generic over the plant, and
receives ``(plant.function, plant.p)``: a new plant is a new plant function and a class that packs its
parameters, nothing else.

Plants must be control-affine, ``r = a(z) + B(z) F``: that is what :meth:`Plant.force` relies on.
The methods ``response``, ``partials`` and ``force`` evaluate the plant function from Python,
vectorised over leading axes.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ._compile import Kernel, as_c, call_plant, jit, jit_inline, solve_small
from ._plant_functions import (PLANT2_SIGNATURE, call_second, second_plant_function, third_order_function, third_order_second,
                               vdp_chain_function, vdp_chain_second)

__all__ = ["PLANT2_SIGNATURE", "second_plant_function", "Plant", "VanDerPolParams", "VanDerPolChain", "CoupledVanDerPol", "VanDerPol", "ThirdOrderOscillator",
           "TABLE1_EXACT", "TABLE1_FACTORS", "approximate_params", "euler_step", "free_motion",
           "open_loop"]


@jit
def evaluate(f, p, Z, FF, R, DZ, DF):
    """The plant function at each of the B states Z (B, n, D) and forces FF (B, D), into R, DZ, DF."""
    n, D = Z.shape[1], Z.shape[2]
    z = np.empty((n, D))
    F = np.empty(D)
    r = np.empty(D)
    dz = np.empty((D, n, D))
    dF = np.empty((D, D))
    for b in range(Z.shape[0]):
        z[:, :] = Z[b]
        F[:] = FF[b]
        call_plant(f, z, F, p, r, dz, dF)
        R[b] = r
        DZ[b] = dz
        DF[b] = dF


@jit
def evaluate_second(f2, p, z, F, w, hzz, hzF):
    """The second plant function at one state z (n, D) and force F (D,), contracted with w (D,), into hzz, hzF."""
    call_second(f2, z, F, p, w, hzz, hzF)


@jit
def force_workspace(n, D):
    """Scratch arrays of :func:`force_into`."""
    return np.empty(D), np.empty((D, n, D)), np.empty((D, D)), np.zeros(D), np.empty(D)


@jit_inline
def force_into(f, p, z, r_target, F, ws):
    """F (D,) with f(z, F) = r_target for a control-affine plant: B(z) F = r_target - a(z), both at F = 0."""
    r, dz, dF, F0, rhs = ws
    F0[:] = 0.0
    call_plant(f, z, F0, p, r, dz, dF)
    for j in range(rhs.size):
        rhs[j] = r_target[j] - r[j]
    solve_small(dF, rhs, F)


@jit
def euler_into(z, r, dt):
    """One explicit Euler step of the chain of integrators, in place: z_m += dt z_{m+1}, z_{n-1} += dt r."""
    n, D = z.shape
    for m in range(n - 1):
        for j in range(D):
            z[m, j] = z[m, j] + dt * z[m + 1, j]
    for j in range(D):
        z[n - 1, j] = z[n - 1, j] + dt * r[j]


@jit
def out_of_bound(z, F, bound):
    """True when |q| or |q'| exceeds ``bound`` or the force is not finite (nan included): a diverged run."""
    n, D = z.shape
    big = 0.0
    fsum = 0.0
    for j in range(D):
        for m in range(min(2, n)):
            big = max(big, abs(z[m, j]))
        fsum += F[j]
    return not (big <= bound and np.isfinite(fsum))


@jit
def open_loop_into(f, p, z, Fseq, dt, bound, Zrec, Rrec, Frec):
    """The plant under the given forces Fseq (S, D), from z (advanced in place), recording state, response
    and force per step. Returns (steps made, diverged) like the tracker's loop."""
    n, D = z.shape
    r = np.empty(D)
    F = np.empty(D)
    dz = np.empty((D, n, D))
    dF = np.empty((D, D))
    for s in range(Fseq.shape[0]):
        F[:] = Fseq[s]
        call_plant(f, z, F, p, r, dz, dF)
        Zrec[s] = z
        Rrec[s] = r
        Frec[s] = F
        euler_into(z, r, dt)
        if out_of_bound(z, F, bound):
            return s + 1, True
    return Fseq.shape[0], False


@jit
def free_motion_into(f, p, z0, steps, dt, Z, R):
    """Free motion (F = 0) by explicit Euler from z0: states Z (steps+1, n, D), responses R (steps+1, D)."""
    n, D = z0.shape
    z = z0.copy()
    F0 = np.zeros(D)
    r = np.empty(D)
    dz = np.empty((D, n, D))
    dF = np.empty((D, D))
    for s in range(steps + 1):
        Z[s] = z
        call_plant(f, z, F0, p, r, dz, dF)
        R[s] = r
        if s < steps:
            euler_into(z, r, dt)


_evaluate, _force, _force_ws = Kernel(evaluate), Kernel(force_into), Kernel(force_workspace)
_free_motion, _evaluate_second = Kernel(free_motion_into), Kernel(evaluate_second)
open_loop = Kernel(open_loop_into)
"""Compiled :func:`open_loop_into` as the closed loop calls it (direct mode)."""


class Plant:
    """What the method needs from a plant: ``function`` and ``p`` (see the module docstring), ``dof``, ``order``.

    The methods evaluate the plant function from Python, vectorised over leading axes.
    """

    dof: int
    order: int
    function = None
    """The compiled plant function (each subclass sets it)."""
    second = None
    """The compiled second plant function (:data:`PLANT2_SIGNATURE`; each subclass sets it)."""
    p: np.ndarray
    """The parameter vector the plant function reads."""

    def _eval(self, z, F):
        z = as_c(z)
        lead = z.shape[:-2]
        Z = as_c(z.reshape((-1, self.order, self.dof)))
        FF = as_c(np.broadcast_to(np.asarray(F, float), lead + (self.dof,)).reshape((-1, self.dof)))
        B, D, n = Z.shape[0], self.dof, self.order
        R, DZ, DF = np.empty((B, D)), np.empty((B, D, n, D)), np.empty((B, D, D))
        _evaluate(self.function, self.p, Z, FF, R, DZ, DF)
        return R.reshape(lead + (D,)), DZ.reshape(lead + (D, n, D)), DF.reshape(lead + (D, D))

    def response(self, z, F) -> np.ndarray:
        """q^(n) for states ``z`` (..., n, D) and forces ``F`` (..., D)."""
        return self._eval(z, F)[0]

    def partials(self, z, F) -> tuple[np.ndarray, np.ndarray]:
        """(dr/dz of shape (..., D, n, D), dr/dF of shape (..., D, D))."""
        _, DZ, DF = self._eval(z, F)
        return DZ, DF

    def second_derivatives(self, z, F, w) -> tuple[np.ndarray, np.ndarray]:
        """The second derivatives ``sum_j w_j d2r_j/dz dz`` (n, D, n, D) and ``.. /dz dF`` (n, D, D) in one state
        ``z`` (n, D) and force ``F`` (D,), contracted with ``w`` (D,): the compiled :attr:`second`."""
        n, D = self.order, self.dof
        hzz, hzF = np.empty((n, D, n, D)), np.empty((n, D, D))
        _evaluate_second(self.second, self.p, as_c(z), as_c(F), as_c(w), hzz, hzF)
        return hzz, hzF

    def force(self, z, r) -> np.ndarray:
        """The force F (D,) giving response ``r`` (D,) in one state ``z`` (n, D)."""
        F = np.empty(self.dof)
        _force(self.function, self.p, as_c(z), as_c(r), F, _force_ws(self.order, self.dof))
        return F


def euler_step(plant: Plant, z, F, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One explicit Euler step of one state z (n, D) under F (D,); returns (z_next, response)."""
    r = plant.response(z, F)
    z_next = as_c(z).copy()
    euler_into(z_next, r, float(dt))
    return z_next, r


@dataclass(frozen=True)
class VanDerPolParams:
    """Parameters of a chain of van der Pol oscillators (paper eq. 9, Table 1).

    Oscillator j obeys ``m_j q_j'' = -k_j (q_j - L0_j) - b_j((q_j - L0_j)^2 - a_j^2) q_j' + coupling + F_j``;
    neighbours j, j+1 are coupled by ``k12 g_j`` with ``g_j = |q_{j+1} - q_j - L12|^sigma sign(.)``
    acting as +k12 g_j on j and -k12 g_j on j+1 (each other's reaction forces).
    """

    m: tuple[float, ...] = (1.0, 2.0)
    """Masses [kg]."""
    k: tuple[float, ...] = (10.0, 15.0)
    """Spring constants [N/m]."""
    L0: tuple[float, ...] = (-5.0, 3.0)
    """Zero-force positions [m]. L10 = -5: the minus sign was lost in the text extraction (docs/DESIGN.md, section 2)."""
    b: tuple[float, ...] = (1.2, 1.3)
    """Viscous damping / excitation coefficients [N s/m]."""
    a: tuple[float, ...] = (0.4, 0.5)
    """Excitation / damping separators [m]."""
    sigma: float = 1.2
    """Nonlinearity exponent of the coupling."""
    k12: float = 16.0
    """Nonlinear coupling stiffness [N m^-sigma]; 0 decouples the oscillators."""
    L12: float = 8.0
    """Relaxed coupling length [m]; not in Table 1, L20 - L10 = 8 by default (docs/DESIGN.md, section 2)."""

    def __post_init__(self):
        n = len(self.m)
        for name in ("k", "L0", "b", "a"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"VanDerPolParams.{name} has {len(getattr(self, name))} entries, m has {n}")
        if any(mi <= 0 for mi in self.m):
            raise ValueError(f"VanDerPolParams.m must be positive, got {self.m}")
        if self.sigma < 1.0 and self.k12 != 0.0:
            raise ValueError(f"VanDerPolParams.sigma must be >= 1 (coupling derivative), got {self.sigma}")

    @property
    def dof(self) -> int:
        return len(self.m)


TABLE1_EXACT = VanDerPolParams()
"""The exact model of Table 1 (with L10 = -5 and L12 = 8)."""

TABLE1_FACTORS = dict(m=(0.5, 1.2), k=(1.2, 0.8), L0=(1.3, 0.9), b=(1.2, 1.2), a=(0.5, 1.2),
                      sigma=1.2, k12=1.1, L12=1.0)
"""Approximate = exact times these factors (Table 1; L12 is not in the table and kept exact)."""


def approximate_params(exact: VanDerPolParams, factors: dict | None = None) -> VanDerPolParams:
    """The approximate model: each parameter of ``exact`` times its factor (default Table 1)."""
    factors = TABLE1_FACTORS if factors is None else factors
    changes = {}
    for name, f in factors.items():
        v = getattr(exact, name)
        if isinstance(v, tuple):
            f = tuple(np.broadcast_to(np.asarray(f, float), (len(v),)))
            changes[name] = tuple(float(x * y) for x, y in zip(v, f))
        else:
            changes[name] = float(v * f)
    return replace(exact, **changes)


class VanDerPolChain(Plant):
    """D van der Pol oscillators in a chain with nearest-neighbour power-law coupling (order 2).

    D = 2 is the paper's plant (eq. 9); D = 1 is the single oscillator of the earlier papers.
    """

    order = 2
    function = vdp_chain_function
    second = vdp_chain_second

    def __init__(self, params: VanDerPolParams = TABLE1_EXACT):
        self.params = params
        self.dof = params.dof
        k12 = params.k12 if params.dof > 1 else 0.0
        self.p = as_c(np.concatenate([params.m, params.k, params.L0, params.b, np.square(params.a),
                                      [params.sigma, k12, params.L12]]))

    def __repr__(self):
        return f"{type(self).__name__}({self.params})"


def CoupledVanDerPol(params: VanDerPolParams = TABLE1_EXACT) -> VanDerPolChain:
    """The paper's plant: two coupled van der Pol oscillators (eq. 9)."""
    if params.dof != 2:
        raise ValueError(f"CoupledVanDerPol needs 2 oscillators, got {params.dof}")
    return VanDerPolChain(params)


def VanDerPol(m=1.0, k=10.0, L0=-5.0, b=1.2, a=0.4) -> VanDerPolChain:
    """A single van der Pol oscillator (one DoF, order 2)."""
    return VanDerPolChain(VanDerPolParams(m=(m,), k=(k,), L0=(L0,), b=(b,), a=(a,), k12=0.0))


class ThirdOrderOscillator(Plant):
    """A one-DoF third-order plant, ``m q''' = -k q - b (q^2 - a^2) q' - c q'' + F``.

    Not in the paper: it shows (and the tests check) that the horizon, the gradient, the solvers and the
    kinematic block work for order n = 3 through the same compiled code.
    """

    order = 3
    dof = 1
    function = third_order_function
    second = third_order_second

    def __init__(self, m=1.0, k=2.0, b=0.5, a=0.5, c=3.0):
        self.m, self.k, self.b, self.a, self.c = float(m), float(k), float(b), float(a), float(c)
        self.p = as_c([self.m, self.k, self.b, self.a, self.c])

    def __repr__(self):
        return f"{type(self).__name__}(m={self.m}, k={self.k}, b={self.b}, a={self.a}, c={self.c})"


def free_motion(plant: Plant, T: float, dt: float = 1e-3, z0=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free motion (F = 0) by explicit Euler from ``z0`` (default: rest at q = 0).

    Returns
    -------
    t : (S+1,) times, S = round(T / dt)
    Z : (S+1, n, D) states
    R : (S+1, D) responses q^(n) (the last one evaluated at the final state)
    """
    if not (dt > 0 and T > 0 and np.isfinite(T) and np.isfinite(dt)):
        raise ValueError(f"free_motion needs finite dt > 0 and T > 0, got dt={dt}, T={T}")
    S = int(round(T / dt))
    z = np.zeros((plant.order, plant.dof)) if z0 is None else as_c(z0).reshape(plant.order, plant.dof)
    Z, R = np.empty((S + 1, plant.order, plant.dof)), np.empty((S + 1, plant.dof))
    _free_motion(plant.function, plant.p, as_c(z), S, float(dt), Z, R)
    return np.arange(S + 1) * dt, Z, R

"""Plants: the controlled system and its approximate model (paper Sec. 2, eq. 9, Table 1).

A plant of ``dof`` degrees of freedom and order ``order`` (n) has the state
``z = [q, q', ..., q^(n-1)]`` stored as an array of shape ``(..., n, D)`` and a
response ``r = q^(n) = f(z, F)`` of shape ``(..., D)``. Every method is
vectorised over the leading axes, so a horizon of K points or a batch of
perturbed horizons (the Jacobian) is evaluated in one call.

The solver uses only the :class:`Plant` protocol: ``response``, ``partials``
(used once, by the analytic gradient of Psi), ``force`` (the approximate model
solved for F, used by the tracking controller) and ``step`` (explicit Euler).
Plants must be control-affine, ``r = a(z) + B(z) F``, which is what ``force``
relies on.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

__all__ = [
    "Plant",
    "VanDerPolParams",
    "VanDerPolChain",
    "CoupledVanDerPol",
    "VanDerPol",
    "ThirdOrderOscillator",
    "TABLE1_EXACT",
    "TABLE1_FACTORS",
    "approximate_params",
    "euler_step",
    "free_motion",
]


class Plant(Protocol):
    """What the horizon, tracking and closed loop need from a plant."""

    dof: int
    order: int

    def response(self, z: np.ndarray, F: np.ndarray) -> np.ndarray:
        """q^(n) for state ``z`` (..., n, D) and force ``F`` (..., D)."""

    def partials(self, z: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dr/dz of shape (..., D, n, D), dr/dF of shape (..., D, D))."""

    def force(self, z: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The force F giving response ``r`` in state ``z``."""


def euler_step(plant: Plant, z: np.ndarray, F: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One explicit Euler step of the chain of integrators; returns (z_next, response).

    ``z_next[m] = z[m] + dt * z[m+1]`` for m < n-1 and ``z_next[n-1] = z[n-1] + dt * f(z, F)``.
    """
    r = plant.response(z, F)
    z_next = np.empty_like(z)
    z_next[..., :-1, :] = z[..., :-1, :] + dt * z[..., 1:, :]
    z_next[..., -1, :] = z[..., -1, :] + dt * r
    return z_next, r


class _ControlAffine:
    """Mixin: ``force`` for a control-affine plant from ``response`` and ``partials``."""

    def force(self, z, r):
        F0 = np.zeros(np.shape(r))
        a = self.response(z, F0)
        _, B = self.partials(z, F0)
        return np.linalg.solve(B, (np.asarray(r) - a)[..., None])[..., 0]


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
    """Zero-force positions [m]. L10 = -5: the minus sign was lost in the text extraction (DESIGN.md 1)."""
    b: tuple[float, ...] = (1.2, 1.3)
    """Viscous damping / excitation coefficients [N s/m]."""
    a: tuple[float, ...] = (0.4, 0.5)
    """Excitation / damping separators [m]."""
    sigma: float = 1.2
    """Nonlinearity exponent of the coupling."""
    k12: float = 16.0
    """Nonlinear coupling stiffness [N m^-sigma]; 0 decouples the oscillators."""
    L12: float = 8.0
    """Relaxed coupling length [m]; not in Table 1, L20 - L10 = 8 by default (DESIGN.md 1)."""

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


class VanDerPolChain(_ControlAffine):
    """D van der Pol oscillators in a chain with nearest-neighbour power-law coupling (order 2).

    D = 2 is the paper's plant (eq. 9); D = 1 is the single oscillator of the earlier papers.
    """

    order = 2

    def __init__(self, params: VanDerPolParams = TABLE1_EXACT):
        self.params = params
        self.dof = params.dof
        self._m = np.asarray(params.m, float)
        self._k = np.asarray(params.k, float)
        self._L0 = np.asarray(params.L0, float)
        self._b = np.asarray(params.b, float)
        self._a2 = np.asarray(params.a, float) ** 2
        from ._kernels import make_response_kernel  # late: _kernels refers back to this class

        self._response_one = make_response_kernel(self)

    def __repr__(self):
        return f"{type(self).__name__}({self.params})"

    def _coupling(self, q):
        """(g, dg/dd) for each of the D-1 links, d = q_{j+1} - q_j - L12."""
        p = self.params
        d = q[..., 1:] - q[..., :-1] - p.L12
        ad = np.abs(d)
        g = ad ** p.sigma * np.sign(d)
        dg = p.sigma * ad ** (p.sigma - 1.0)
        return g, dg

    def response(self, z, F):
        z = np.asarray(z, float)
        if z.ndim == 2 and self._response_one is not None:  # one state: the compiled kernel
            return self._response_one(z, F)
        q, v = z[..., 0, :], z[..., 1, :]
        y = q - self._L0
        force = -self._k * y - self._b * (y * y - self._a2) * v + F
        if self.dof > 1 and self.params.k12 != 0.0:
            g, _ = self._coupling(q)
            c = self.params.k12 * g
            force = force.copy()
            force[..., :-1] += c
            force[..., 1:] -= c
        return force / self._m

    def partials(self, z, F):
        z = np.asarray(z, float)
        q, v = z[..., 0, :], z[..., 1, :]
        D = self.dof
        shape = q.shape[:-1]
        y = q - self._L0
        eye = np.eye(D)
        dr_dz = np.zeros(shape + (D, 2, D))
        dq = np.zeros(shape + (D, D))
        idx = np.arange(D)
        dq[..., idx, idx] = -self._k - 2.0 * self._b * y * v
        if D > 1 and self.params.k12 != 0.0:
            _, dg = self._coupling(q)
            kd = self.params.k12 * dg  # (..., D-1)
            j = np.arange(D - 1)
            # link j acts +k12 g on j and -k12 g on j+1; dg/dq_j = -g', dg/dq_{j+1} = +g'
            dq[..., j, j] -= kd
            dq[..., j, j + 1] += kd
            dq[..., j + 1, j] += kd
            dq[..., j + 1, j + 1] -= kd
        dr_dz[..., :, 0, :] = dq / self._m[:, None]
        dr_dz[..., idx, 1, idx] = -self._b * (y * y - self._a2) / self._m
        dr_dF = np.broadcast_to(eye / self._m[:, None], shape + (D, D))
        return dr_dz, dr_dF

    def force(self, z, r):
        """F = m (r - f(z, 0)): exact here because dr/dF = diag(1/m) does not depend on the state."""
        return self._m * (np.asarray(r, float) - self.response(z, np.zeros(np.shape(r))))


def CoupledVanDerPol(params: VanDerPolParams = TABLE1_EXACT) -> VanDerPolChain:
    """The paper's plant: two coupled van der Pol oscillators (eq. 9)."""
    if params.dof != 2:
        raise ValueError(f"CoupledVanDerPol needs 2 oscillators, got {params.dof}")
    return VanDerPolChain(params)


def VanDerPol(m=1.0, k=10.0, L0=-5.0, b=1.2, a=0.4) -> VanDerPolChain:
    """A single van der Pol oscillator (one DoF, order 2)."""
    return VanDerPolChain(VanDerPolParams(m=(m,), k=(k,), L0=(L0,), b=(b,), a=(a,), k12=0.0))


class ThirdOrderOscillator(_ControlAffine):
    """A one-DoF third-order plant, ``m q''' = -k q - b (q^2 - a^2) q' - c q'' + F``.

    Not in the paper: it exists to show (and test) that the horizon, the gradient and the
    kinematic block work for order n = 3 without touching the solver.
    """

    order = 3
    dof = 1

    def __init__(self, m=1.0, k=2.0, b=0.5, a=0.5, c=3.0):
        self.m, self.k, self.b, self.a, self.c = float(m), float(k), float(b), float(a), float(c)

    def response(self, z, F):
        z = np.asarray(z, float)
        q, v, acc = z[..., 0, :], z[..., 1, :], z[..., 2, :]
        return (-self.k * q - self.b * (q * q - self.a ** 2) * v - self.c * acc + F) / self.m

    def partials(self, z, F):
        z = np.asarray(z, float)
        q, v = z[..., 0, :], z[..., 1, :]
        shape = q.shape[:-1]
        dr_dz = np.empty(shape + (1, 3, 1))
        dr_dz[..., 0, 0, 0] = (-self.k - 2.0 * self.b * q[..., 0] * v[..., 0]) / self.m
        dr_dz[..., 0, 1, 0] = -self.b * (q[..., 0] ** 2 - self.a ** 2) / self.m
        dr_dz[..., 0, 2, 0] = -self.c / self.m
        dr_dF = np.full(shape + (1, 1), 1.0 / self.m)
        return dr_dz, dr_dF


def free_motion(plant: Plant, T: float, dt: float = 1e-3, z0=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free motion (F = 0) by explicit Euler from ``z0`` (default: rest at q = 0).

    Returns
    -------
    t : (S+1,) times, S = round(T / dt)
    Z : (S+1, n, D) states
    R : (S+1, D) responses q^(n) (the last one evaluated at the final state)
    """
    if dt <= 0 or T <= 0:
        raise ValueError(f"free_motion needs dt > 0 and T > 0, got dt={dt}, T={T}")
    S = int(round(T / dt))
    z = np.zeros((plant.order, plant.dof)) if z0 is None else np.array(z0, float)
    from ._kernels import make_free_motion_kernel  # late: _kernels refers back to this module

    kernel = make_free_motion_kernel(plant)
    if kernel is not None:
        Z, R = kernel(z, S, dt)
        return np.arange(S + 1) * dt, Z, R
    Z = np.empty((S + 1,) + z.shape)
    R = np.empty((S + 1, plant.dof))
    F0 = np.zeros(plant.dof)
    Z[0] = z
    for s in range(S):
        Z[s + 1], R[s] = euler_step(plant, Z[s], F0, dt)
    R[S] = plant.response(Z[S], F0)
    return np.arange(S + 1) * dt, Z, R

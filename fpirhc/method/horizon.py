"""One horizon of the receding-horizon problem: layout, constraints, Psi and its analytic gradient.

Grid points 1..N (0-based 0..N-1 in code), spacing dt. For a plant of order n the first n points
are fixed by the plant's current state (``q(1) = q``, ``q(2) = q + dt q'`` for n = 2; in general the
forward differences ``Delta^m q(1) / dt^m = q^(m)``), leaving K = N - n active points. Per degree of
freedom j the unknowns are ``q_j(n+1..N)``, ``F_j(1..K)`` and ``lambda_j(1..K)``, laid out as the
paper does::

    x = [q_1(n+1..N), ..., q_D(n+1..N), F_1(1..K), ..., F_D(1..K), lambda_1(1..K), ..., lambda_D(1..K)]

Constraint i = 1..K (paper Sec. 3, generalised to order n with forward differences)::

    c_j(i) = Delta^n q_j(i) / dt^n - f_j(z(i), F(i)),   z_m(i) = Delta^m q(i) / dt^m,  m < n

so c = 0 exactly when q is the explicit-Euler trajectory of the model ``f`` under F. With
``e = qN - q`` (nominal minus optimised)::

    Psi = sum_{points n+1..N-1} C(e) + T(e(N)) + sum_i P(F(i)) + sum_j sum_i lambda_j(i) c_j(i)

Every method takes ``x`` of shape ``(nx,)`` or a batch ``(..., nx)``; there is no Python loop over
variables (only over the n+1 stencil offsets).
"""
from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np

from ._kernels import make_grad_kernel
from .costs import HorizonCosts
from .plant import Plant

__all__ = ["HorizonProblem", "difference_stencils", "MIN_HORIZON_MARGIN"]

MIN_HORIZON_MARGIN = 2
"""N must be at least order + 2, i.e. N >= 4 for a second-order plant (K >= 2 active points)."""


@lru_cache(maxsize=64)
def _fixed_matrix(n: int, dt: float) -> np.ndarray:
    """``P(1+s) = sum_m C(s, m) dt^m z_m``: the first n points from the state (the Euler chain)."""
    Cm = np.array([[comb(s, m) * dt ** m if m <= s else 0.0 for m in range(n)] for s in range(n)])
    Cm.flags.writeable = False
    return Cm


@lru_cache(maxsize=64)
def difference_stencils(n: int, dt: float) -> np.ndarray:
    """Forward-difference weights ``S[m, s]`` with ``Delta^m q(i) / dt^m = sum_s S[m, s] q(i+s)``, m = 0..n."""
    S = np.zeros((n + 1, n + 1))
    for m in range(n + 1):
        for s in range(m + 1):
            S[m, s] = (-1) ** (m - s) * comb(m, s) / dt ** m
    S.flags.writeable = False  # cached: shared
    return S


class HorizonProblem:
    """The optimisation task of one horizon.

    Parameters
    ----------
    plant : Plant
        The model used in the constraints (the approximate model in the paper).
    z0 : array (n, D)
        Plant state at the horizon's first point.
    nominal : array (N, D)
        Nominal trajectory qN at the N grid points.
    dt : float
        Grid spacing.
    costs : HorizonCosts
        C, T and P.
    backend : {'auto', 'numpy'}
        'auto' evaluates :meth:`grad` with the compiled kernel of :mod:`fpirhc.method._kernels` where one
        exists for this plant (numba installed); 'numpy' always uses the reference implementation.
    """

    def __init__(self, plant: Plant, z0, nominal, dt: float, costs: HorizonCosts, backend: str = "auto"):
        self.plant = plant
        self.costs = costs
        self.dt = float(dt)
        self.n = n = plant.order
        self.D = D = plant.dof
        self.nominal = np.asarray(nominal, float)
        self.N = N = self.nominal.shape[0]
        if N < n + MIN_HORIZON_MARGIN:
            raise ValueError(f"horizon N={N} too short: needs N >= {n + MIN_HORIZON_MARGIN} for order {n}")
        if self.nominal.shape != (N, D):
            raise ValueError(f"nominal must have shape (N, {D}), got {self.nominal.shape}")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.K = K = N - n
        self.nx = 3 * D * K
        self.S = difference_stencils(n, self.dt)
        z0 = np.asarray(z0, float).reshape(n, D)
        self.z0 = z0
        # fixed points from the state: P(1+s) = sum_m C(s, m) dt^m z_m (the Euler chain)
        self.fixed = _fixed_matrix(n, self.dt) @ z0
        self._window = np.arange(K)[:, None] + np.arange(n + 1)[None, :]  # (K, n+1) point index i+s
        if backend not in ("auto", "numpy"):
            raise ValueError(f"backend={backend!r} unknown; allowed: auto, numpy")
        self._grad_kernel = make_grad_kernel(self) if backend == "auto" else None
        self.backend = "numba" if self._grad_kernel is not None else "numpy"

    # ---- layout -------------------------------------------------------------------------------
    def split(self, x):
        """(q, F, lambda), each of shape (..., D, K), views into ``x``."""
        x = np.asarray(x, float)
        D, K = self.D, self.K
        s = x.shape[:-1]
        return (x[..., :D * K].reshape(s + (D, K)),
                x[..., D * K:2 * D * K].reshape(s + (D, K)),
                x[..., 2 * D * K:].reshape(s + (D, K)))

    def join(self, q, F, lam):
        """Inverse of :meth:`split`."""
        q, F, lam = np.broadcast_arrays(*(np.asarray(a, float) for a in (q, F, lam)))
        s = q.shape[:-2]
        return np.concatenate([q.reshape(s + (-1,)), F.reshape(s + (-1,)), lam.reshape(s + (-1,))], axis=-1)

    def points(self, x):
        """All N grid points (..., N, D): the n fixed ones and the optimised q."""
        q = np.swapaxes(self.split(x)[0], -1, -2)
        if q.ndim == 2:
            return np.concatenate([self.fixed, q])
        fixed = np.broadcast_to(self.fixed, q.shape[:-2] + self.fixed.shape)
        return np.concatenate([fixed, q], axis=-2)

    def initial_guess(self):
        """Paper's start: q(n+1..N) = nominal, F = 0, lambda = 0."""
        return np.concatenate([self.nominal[self.n:].T.ravel(), np.zeros(2 * self.D * self.K)])

    # ---- the constraints solved for q (single shooting) -----------------------------------------
    def rollout(self, F):
        """The points q(n+1..N), shape (..., D, K), on which every constraint holds for the forces F (..., D, K).

        ``c(i) = 0`` is linear in the newest point ``q(i+n)`` (coefficient ``S[n, n] = 1 / dt^n``), so the
        trajectory is found point by point: the explicit-Euler integration of the model under F from
        the horizon's state (``rollout(0)`` is the model's free motion; :meth:`estimate` is the same with
        the fixed points included).
        """
        P = self._points_from_forces(np.swapaxes(np.asarray(F, float), -1, -2))
        return np.swapaxes(P[..., self.n:, :], -1, -2)

    def multipliers(self, q, F):
        """The lambda (..., D, K) that makes the q block of grad Psi zero at (q, F): the adjoint equations.

        The q block of grad Psi is linear in lambda and, at point p, involves lambda(p-n..p) with the
        coefficient of lambda(p-n) equal to ``S[n, n] I``; so lambda follows by back-substitution from
        the last point. At ``q = rollout(F)`` the F block of grad Psi is then the gradient of the reduced
        cost ``F -> cost(rollout(F), F)``.
        """
        q = np.asarray(q, float)
        F = np.asarray(F, float)
        n, K, S = self.n, self.K, self.S
        x = self.join(q, F, np.zeros_like(q))
        z, _ = self._stencil_state(self.points(x))
        dr_dz, _ = self.plant.partials(z, np.swapaxes(F, -1, -2))  # (..., K, D, n, D)
        e = self.nominal[n:].T - q
        dC = np.empty(e.shape)  # d cost / d e at the optimised points (..., D, K)
        dC[..., :-1] = self.costs.C.derivative(e[..., :-1])
        dC[..., -1] = self.costs.T.derivative(e[..., -1])
        dC = np.swapaxes(dC, -1, -2)  # (..., K, D)
        lam = np.zeros(dC.shape)
        Lz = np.zeros(dC.shape[:-1] + (n, self.D))  # sum_j lambda_j(i) dr_j/dz_mk(i): (..., K, n, D)
        for i in range(K - 1, -1, -1):
            p = i + n  # grid point whose q-gradient fixes lambda(i)
            acc = dC[..., i, :].copy()
            for s in range(n):  # constraints ii = p - s > i touch point p with stencil offset s
                ii = p - s
                if ii < K:
                    acc -= lam[..., ii, :] * S[n, s] - np.einsum("...mk,m->...k", Lz[..., ii, :, :], S[:n, s])
            lam[..., i, :] = acc / S[n, n]
            Lz[..., i, :, :] = np.einsum("...j,...jmk->...mk", lam[..., i, :], dr_dz[..., i, :, :, :])
        return np.swapaxes(lam, -1, -2)

    def feasible_point(self, F, polish: bool = True):
        """x on the constraint manifold for the forces F (D, K): ``q = rollout(F)``, lambda from the adjoint.

        The residuals of ``rollout(F)`` carry its round-off, O(eps |q| / dt^n) (about 1e-9 for dt = 1e-3).
        ``polish`` removes it as seen by :meth:`grad`: one Newton step on ``c = 0`` in F alone,
        ``F <- F + (dr/dF)^-1 c`` with ``c`` the lambda block of :meth:`grad` (the model is affine in F, so
        one step is exact), then lambda again.
        """
        F = np.asarray(F, float)
        q = self.rollout(F)
        x = self.join(q, F, self.multipliers(q, F))
        if polish:
            c = np.swapaxes(self.split(self.grad(x))[2], -1, -2)  # (..., K, D)
            z, _ = self._stencil_state(self.points(x))
            _, B = self.plant.partials(z, np.swapaxes(F, -1, -2))
            F = F + np.swapaxes(np.linalg.solve(B, c[..., None])[..., 0], -1, -2)
            x = self.join(q, F, self.multipliers(q, F))
        return x

    def reduced_cost(self, F):
        """``cost(rollout(F), F)``: C + T + P with the constraints eliminated."""
        F = np.asarray(F, float)
        q = self.rollout(F)
        return self.cost(self.join(q, F, np.zeros_like(q)))

    # ---- model on the grid --------------------------------------------------------------------
    def differences(self, P):
        """Forward differences ``Delta^m q(i) / dt^m``, m = 0..n, at i = 1..K: shape (..., K, n+1, D).

        ``[..., :n, :]`` is the state z(i) the constraints feed to the model, ``[..., n, :]`` the
        n-th difference the model's response must equal.
        """
        W = P[..., self._window, :]  # (..., K, n+1, D)
        return np.einsum("ms,...ksd->...kmd", self.S, W)

    def _stencil_state(self, P):
        """(z (..., K, n, D), Delta^n q / dt^n (..., K, D)) from points P (..., N, D)."""
        d = self.differences(P)
        return d[..., :self.n, :], d[..., self.n, :]

    def residuals(self, x):
        """Constraint residuals c, shape (..., D, K) (zero on the Euler trajectory of the model)."""
        _, F, _ = self.split(x)
        z, dn = self._stencil_state(self.points(x))
        c = dn - self.plant.response(z, np.swapaxes(F, -1, -2))
        return np.swapaxes(c, -1, -2)

    def cost(self, x):
        """C + T + P (Psi without the Lagrange term)."""
        if self._grad_kernel is not None and np.ndim(x) == 1:
            return self._grad_kernel.cost(x)
        return self.cost_reference(x)

    def cost_reference(self, x):
        """:meth:`cost` by the numpy formulas (batched; the reference of the compiled one)."""
        q, F, _ = self.split(x)
        e = self.nominal[self.n:].T - q
        c = self.costs
        return (c.C.value(e[..., :-1]).sum((-1, -2)) + c.T.value(e[..., -1]).sum(-1)
                + c.P.value(F).sum((-1, -2)))

    def psi(self, x):
        """The auxiliary function Psi."""
        _, _, lam = self.split(x)
        return self.cost(x) + (lam * self.residuals(x)).sum((-1, -2))

    def grad(self, x):
        """Analytic grad Psi, shape (..., nx), in the layout of :meth:`split`."""
        if self._grad_kernel is not None:
            return self._grad_kernel(x)
        return self.grad_reference(x)

    def grad_reference(self, x):
        """grad Psi by the vectorised numpy formulas (the reference the compiled kernel is tested against)."""
        x = np.asarray(x, float)
        q, F, lam = self.split(x)
        n, K = self.n, self.K
        P = self.points(x)
        z, dn = self._stencil_state(P)
        Ft = np.swapaxes(F, -1, -2)  # (..., K, D)
        lt = np.swapaxes(lam, -1, -2)  # (..., K, D)
        r = self.plant.response(z, Ft)
        dr_dz, dr_dF = self.plant.partials(z, Ft)  # (..., K, D, n, D), (..., K, D, D)
        # d/dP_k(i+s) of sum_j lam_j(i) c_j(i) = lam_k(i) S[n,s] - sum_{j,m} lam_j(i) dr_j/dz_mk S[m,s]
        Lz = np.einsum("...ij,...ijmk->...imk", lt, dr_dz)
        w = lt[..., :, None, :] * self.S[n][:, None] - np.einsum("...imk,ms->...isk", Lz, self.S[:n])
        gP = np.zeros(P.shape)
        for s in range(n + 1):
            gP[..., s:s + K, :] += w[..., :, s, :]
        gq = np.swapaxes(gP[..., n:, :], -1, -2)  # (..., D, K)
        e = self.nominal[n:].T - q
        c = self.costs
        gq[..., :-1] -= c.C.derivative(e[..., :-1])
        gq[..., -1] -= c.T.derivative(e[..., -1])
        gF = c.P.derivative(F) - np.swapaxes(np.einsum("...ij,...ijk->...ik", lt, dr_dF), -1, -2)
        glam = np.swapaxes(dn - r, -1, -2)
        return self.join(gq, gF, glam)

    # ---- trajectories from forces -------------------------------------------------------------
    def estimate(self, F):
        """qRealEst: the model integrated by Euler under forces F (D, K) from the fixed points.

        Returns the N points (N, D); they satisfy ``residuals == 0`` with these forces.
        """
        if self._grad_kernel is not None:
            return self._grad_kernel.points_from_forces(F)
        F = np.asarray(F, float).reshape(self.D, self.K).T
        return self._points_from_forces(F)

    def _points_from_forces(self, F):
        """Solve c(i) = 0 for q(i+n) point by point (the Euler recursion of the stencil); F (..., K, D)."""
        n, S = self.n, self.S
        P = np.empty(F.shape[:-2] + (self.N, self.D))
        P[..., :n, :] = self.fixed
        for i in range(self.K):
            W = P[..., i:i + n, :]  # points i..i+n-1 known
            z = S[:n, :n] @ W
            r = self.plant.response(z, F[..., i, :])
            # S[n, n] q(i+n) + sum_{s<n} S[n, s] q(i+s) = r
            P[..., i + n, :] = (r - S[n, :n] @ W) / S[n, n]
        return P

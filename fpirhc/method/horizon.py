"""One horizon of the receding-horizon problem: layout, constraints, Psi and its analytic gradient.

Grid points 1..N (0-based 0..N-1 in code), spacing dt. For a plant of order n the first n points
are fixed by the plant's current state (``q(1) = q``, ``q(2) = q + dt q'`` for n = 2; in general the
forward differences ``Delta^m q(1) / dt^m = q^(m)``), leaving K = N - n active points. Per degree of
freedom j the unknowns are ``q_j(n+1..N)``, ``F_j(1..K)`` and ``lambda_j(1..K)``, laid out as the
paper does::

    x = [q_1(n+1..N), ..., q_D(n+1..N), F_1(1..K), ..., F_D(1..K), lambda_1(1..K), ..., lambda_D(1..K)]

Constraint i = 1..K (paper Sec. 3, generalised to order n with forward differences)::

    c_j(i) = Delta^n q_j(i) / dt^n - f_j(z(i), F(i)),   z_m(i) = Delta^m q(i) / dt^m,  m < n

so c = 0 exactly when q is the explicit-Euler trajectory of the model ``f`` under F. The paper prints the
constraint as "(qH(i+2) - 2 qH(i+1) + qH(i)) / dt^2 - q''H(i) = 0" and leaves open the difference that feeds
the model's velocity and the constraint's scale: :class:`ConstraintSettings` selects them (backward or
central differences read the point before the window, for i = 1 the point ``q(t) - dt q'(t)``). With
``e = qN - q`` (nominal minus optimised)::

    Psi = sum_{points n+1..N-1} C(e) + T(e(N)) + sum_i P(F(i)) + sum_j sum_i lambda_j(i) c_j(i)

The math is in :mod:`fpirhc.method._horizon_kernels`, written once for any plant and compiled; this class
holds the data of one horizon and the layout. ``grad``, ``cost``, ``residuals`` and ``psi`` take ``x`` of
shape ``(nx,)`` or a batch ``(..., nx)``; ``rollout``, ``multipliers`` and ``feasible_point`` take forces
``(D, K)`` or a batch ``(..., D, K)``.
"""
from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np

from . import _horizon_kernels as hk
from . import _jacobian_kernels as jk
from ._compile import Kernel, as_c
from .costs import HorizonCosts
from .jacobian import coloured_columns
from .plant import Plant
from .settings import CONSTRAINT_SCALES, CONSTRAINT_VELOCITIES, ConstraintSettings

__all__ = ["HorizonProblem", "ConstraintSettings", "CONSTRAINT_SCALES", "CONSTRAINT_VELOCITIES",
           "difference_stencils", "constraint_stencils", "constraint_weights", "constraint_extras", "fixed_matrix",
           "MIN_HORIZON_MARGIN"]

MIN_HORIZON_MARGIN = 2
"""N must be at least order + 2, i.e. N >= 4 for a second-order plant (K >= 2 active points)."""

_workspace = Kernel(hk.workspace)
_horizon_state_into = Kernel(hk.horizon_state_into)
_grad_into = Kernel(hk.grad_into)
_grad_batch = Kernel(hk.grad_batch)
_cost_of = Kernel(hk.cost_of)
_cost_batch = Kernel(hk.cost_batch)
_jacobian_into = Kernel(jk.jacobian_into)
_jacobian_exact_into = Kernel(jk.jacobian_exact_into)
_rollout_into = Kernel(hk.rollout_into)
_rollout_points = Kernel(hk.rollout_points)
_multipliers_at = Kernel(hk.multipliers_at)
_feasible_into = Kernel(hk.feasible_into)
_reduced_cost = Kernel(hk.reduced_cost)
_differences_into = Kernel(hk.differences_into)


@lru_cache(maxsize=64)
def fixed_matrix(n: int, dt: float) -> np.ndarray:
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
    return S  # cached and shared: callers do not modify it


@lru_cache(maxsize=64)
def constraint_stencils(n: int, dt: float, velocity: str = "forward") -> tuple[np.ndarray, np.ndarray]:
    """(S, b): the constraint's weights ``z_m(i) = sum_s S[m, s] q(i+s) + b_m q(i-1)``, ``Delta^n q(i) / dt^n
    = sum_s S[n, s] q(i+s)`` for ``constraint.velocity`` (b = 0 for 'forward': :func:`difference_stencils`)."""
    S = difference_stencils(n, dt)
    b = np.zeros(n + 1)
    if velocity == "forward":
        return S, b
    if n != 2:
        raise ValueError(f"constraint.velocity={velocity!r} needs a second-order model (order {n}: 'forward' only)")
    S = S.copy()
    if velocity == "backward":  # z_1 = (q(i) - q(i-1)) / dt
        S[1] = (1.0 / dt, 0.0, 0.0)
        b[1] = -1.0 / dt
    else:  # central: z_1 = (q(i+1) - q(i-1)) / (2 dt)
        S[1] = (0.0, 0.5 / dt, 0.0)
        b[1] = -0.5 / dt
    S.flags.writeable = b.flags.writeable = False
    return S, b


def constraint_weights(plant: Plant, scale: str, dt: float) -> np.ndarray:
    """w (D,) of ``constraint.scale``: 1 ('acceleration'), dt^n ('position') or the model's mass of each DoF
    ('force': 1 / (dq_j^(n) / dF_j), read from the plant function at rest; m_j for the van der Pol models)."""
    D, n = plant.dof, plant.order
    if scale == "acceleration":
        return np.ones(D)
    if scale == "position":
        return np.full(D, float(dt) ** n)
    DF = plant.partials(np.zeros((n, D)), np.zeros(D))[1]
    return 1.0 / np.diag(DF)


def constraint_extras(plant: Plant, constraint: ConstraintSettings, dt: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(S, E, band) of ``constraint`` on a grid of spacing dt: the constraint's stencils
    (:func:`constraint_stencils`), the extras E of :mod:`fpirhc.method._horizon_kernels` with row 0 the weights
    (:func:`constraint_weights`), row 2 the previous point's weights b and row 1 (the point before the window,
    set per horizon) zero, and how many time indices J couples on either side (n, or n + 1 when b is not zero)."""
    n, D = plant.order, plant.dof
    S, b = constraint_stencils(n, dt, constraint.velocity)
    E = np.zeros((3, max(D, n + 1)))
    E[0, :D] = constraint_weights(plant, constraint.scale, dt)
    E[2, :n + 1] = b
    return S, E, n + int(bool(b.any()))


def _rows(a, width):
    """``a`` as C-contiguous rows of ``width`` and a function restoring the leading shape."""
    a = np.asarray(a, float)
    lead = a.shape[:-1] if a.ndim > 1 else ()
    return as_c(a.reshape(-1, width)), lead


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
    constraint : ConstraintSettings
        The constraint's velocity difference and scale (default: the paper's formula, explicit Euler).
    """

    def __init__(self, plant: Plant, z0, nominal, dt: float, costs: HorizonCosts,
                 constraint: ConstraintSettings = ConstraintSettings()):
        self.plant = plant
        self.costs = costs
        self.dt = float(dt)
        self.n = n = plant.order
        self.D = D = plant.dof
        self.nominal = as_c(nominal)
        self.N = N = self.nominal.shape[0]
        if N < n + MIN_HORIZON_MARGIN:
            raise ValueError(f"horizon N={N} too short: needs N >= {n + MIN_HORIZON_MARGIN} for order {n}")
        if self.nominal.shape != (N, D):
            raise ValueError(f"nominal must have shape (N, {D}), got {self.nominal.shape}")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.K = K = N - n
        self.nx = 3 * D * K
        self.constraint = constraint
        self.S, Etpl, self.band = constraint_extras(plant, constraint, self.dt)
        """S: the constraint's stencils; band: how many time indices J couples on either side (its colouring)."""
        self.z0 = as_c(z0).reshape(n, D)
        self.weights = Etpl[0, :D].copy()
        """w_j: constraint j's residual is w_j times the printed one (``constraint.scale``)."""
        self.reads_previous = self.band > n
        """True when the state reads the point before the window (backward or central velocity)."""
        # the fixed points from the state, P(1+s) = sum_m C(s, m) dt^m z_m (the Euler chain), and the point before
        # the window, by the closed loop's kernel
        self.fixed, E = np.empty((n, D)), np.empty_like(Etpl)
        self._Etpl, self._owned = Etpl, False
        _horizon_state_into(fixed_matrix(n, self.dt), Etpl, self.z0, self.dt, self.fixed, E)
        self.H = (plant.function, plant.p, self.fixed, self.nominal, self.S, costs.matrix, E)
        """The horizon as the compiled kernels take it."""
        self._ws = None

    def reset(self, z0, nominal) -> "HorizonProblem":
        """The same horizon shape at another state z0 (n, D) and nominal window (N, D), in place: the arrays the
        kernels take are overwritten, nothing is rebuilt (the thin call path of :class:`~fpirhc.method.optimizer.
        HorizonSolver`, ~2 us instead of ~14 us for a new problem). The first reset copies the arrays the problem
        was built on, so that the caller's are never written."""
        if not self._owned:
            self.z0, self.nominal, self._owned = self.z0.copy(), self.nominal.copy(), True
            self.H = self.H[:3] + (self.nominal,) + self.H[4:]
        if np.shape(nominal) != self.nominal.shape or np.size(z0) != self.z0.size:
            raise ValueError(f"reset: z0 must have {self.z0.size} entries and nominal shape {self.nominal.shape}, "
                             f"got {np.size(z0)} and {np.shape(nominal)}")
        self.z0.ravel()[:] = np.ravel(z0)
        self.nominal[...] = nominal
        _horizon_state_into(fixed_matrix(self.n, self.dt), self._Etpl, self.z0, self.dt, self.fixed, self.H[6])
        return self

    @property
    def ws(self):
        """The kernels' workspace for this horizon (made on first use)."""
        if self._ws is None:
            self._ws = _workspace(self.N, self.D, self.n)
        return self._ws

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

    # ---- Psi and its gradient -----------------------------------------------------------------
    def grad(self, x):
        """Analytic grad Psi, shape (..., nx), in the layout of :meth:`split`."""
        X, lead = _rows(x, self.nx)
        G = np.empty_like(X)
        if X.shape[0] == 1:
            _grad_into(self.H, self.ws, X[0], G[0])
        else:
            _grad_batch(self.H, X, G)
        return G.reshape(lead + (self.nx,))

    def cost(self, x):
        """C + T + P (Psi without the Lagrange term)."""
        X, lead = _rows(x, self.nx)
        if not lead:
            return _cost_of(self.H, self.ws, X[0])
        out = np.empty(X.shape[0])
        _cost_batch(self.H, X, out)
        return out.reshape(lead)

    def residuals(self, x):
        """Constraint residuals c, shape (..., D, K): the lambda block of grad Psi, weighted by ``constraint.scale``
        (zero on the model's trajectory)."""
        return self.split(self.grad(x))[2]

    def psi(self, x):
        """The auxiliary function Psi."""
        return self.cost(x) + (self.split(x)[2] * self.residuals(x)).sum((-1, -2))

    def jacobian(self, x, dx: float = 1e-10, mode: str = "auto", g=None):
        """The Jacobian of grad Psi at x: (J (nx, nx), gradient evaluations).

        ``mode``: forward differences 'full' (one column at a time, as the paper), 'coloured' (banded groups)
        or 'auto' (fewer evaluations); see :mod:`fpirhc.method.jacobian`. 'exact': the analytic second
        derivatives (the plant's second plant function; counted as one evaluation). ``g``: grad Psi at x if
        already known (forward differences only).
        """
        x = as_c(x)
        J = np.empty((self.nx, self.nx))
        if mode == "exact":
            _jacobian_exact_into(self.H, self.plant.second, self.ws, x, J)
            return J, 1
        g0 = self.grad(x) if g is None else as_c(g)
        colour, pattern, ncol = coloured_columns(self.D, self.K, self.band, mode)
        _jacobian_into(self.H, self.ws, x, g0, float(dx), colour, pattern, ncol, J, False)
        return J, ncol

    # ---- the constraints solved for q (single shooting) -----------------------------------------
    def _forces(self, F):
        return _rows(np.asarray(F, float).reshape(np.shape(F)[:-2] + (self.D * self.K,)), self.D * self.K)

    def rollout(self, F):
        """The points q(n+1..N), shape (..., D, K), on which every constraint holds for the forces F (..., D, K).

        ``c(i) = 0`` is linear in the newest point ``q(i+n)``, so the trajectory is found point by point:
        the explicit-Euler integration of the model under F from the horizon's state (``rollout(0)`` is
        the model's free motion; :meth:`estimate` is the same with the fixed points included).
        """
        FF, lead = self._forces(F)
        out = np.empty((FF.shape[0], self.D, self.K))
        for b in range(FF.shape[0]):
            _rollout_into(self.H, self.ws, FF[b], 0)
            out[b] = self.ws[0][self.n:].T
        return out.reshape(lead + (self.D, self.K))

    def multipliers(self, q, F):
        """The lambda (D, K) that makes the q block of grad Psi zero at (q, F): the adjoint equations.

        The q block of grad Psi is linear in lambda and, at point p, involves lambda(p-n..p) with the
        coefficient of lambda(p-n) equal to ``S[n, n] I``; so lambda follows by back-substitution from the
        last point. At ``q = rollout(F)`` the F block of grad Psi is then the gradient of the reduced cost
        ``F -> cost(rollout(F), F)``.
        """
        x = as_c(self.join(q, F, np.zeros((self.D, self.K))))
        lam = np.empty(self.D * self.K)
        _multipliers_at(self.H, self.ws, x, lam)
        return lam.reshape(self.D, self.K)

    def feasible_point(self, F, polish: bool = True):
        """x on the constraint manifold for the forces F (..., D, K): ``q = rollout(F)``, lambda from the adjoint.

        The residuals of ``rollout(F)`` carry its round-off, O(eps |q| / dt^n) (about 1e-9 for dt = 1e-3).
        ``polish`` removes it as seen by :meth:`grad`: one Newton step on ``c = 0`` in F alone,
        ``F <- F + (dr/dF)^-1 c`` (the model is affine in F, so one step is exact), then lambda again.
        """
        FF, lead = self._forces(F)
        X = np.empty((FF.shape[0], self.nx))
        for b in range(FF.shape[0]):
            _feasible_into(self.H, self.ws, FF[b], X[b], bool(polish), 0)
        return X.reshape(lead + (self.nx,))

    def reduced_cost(self, F):
        """``cost(rollout(F), F)``: C + T + P with the constraints eliminated."""
        FF, lead = self._forces(F)
        out = np.array([_reduced_cost(self.H, self.ws, FF[b]) for b in range(FF.shape[0])])
        return out.reshape(lead) if lead else float(out[0])

    # ---- trajectories -------------------------------------------------------------------------
    def differences(self, P):
        """Forward differences ``Delta^m q(i) / dt^m``, m = 0..n, at i = 1..K of the points P (N, D): (K, n+1, D).

        ``[:, :n, :]`` is the state z(i) the constraints feed to the model, ``[:, n, :]`` the n-th difference
        the model's response must equal.
        """
        out = np.empty((self.K, self.n + 1, self.D))
        _differences_into(as_c(P), difference_stencils(self.n, self.dt), out)
        return out

    def estimate(self, F):
        """qRealEst: the model integrated by Euler under forces F (D, K) from the fixed points.

        Returns the N points (N, D); they satisfy ``residuals == 0`` with these forces.
        """
        out = np.empty((self.N, self.D))
        _rollout_points(self.H, as_c(np.asarray(F, float).ravel()), out)
        return out

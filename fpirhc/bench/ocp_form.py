"""fpirhc's horizon NLP posed as a discrete optimal control problem in the state (q, v), for the OCP solvers
(FATROP through CasADi, :mod:`fpirhc.bench.fatrop`; acados, :mod:`fpirhc.bench.acados_worker`).

Stage k = 0..K (K = N - 2) has the state ``x_k = (q_k, v_k)`` (2 D) and, for k < K, the input ``u_k = F_k`` (D):

- ``x_0 = (q(t), q'(t))``, the plant's state (fixed: an equality on x_0, or acados' x0 bound);
- ``q_{k+1} = q_k + dt v_k``, ``v_{k+1} = v_k + dt f(q_k, v_k, F_k)``: one explicit-Euler step of the model ``f``
  (:func:`fpirhc.method._ipopt._vdp_response`, the expression IPOPT's and do-mpc's reference use), so that
  ``q_k`` is fpirhc's grid point ``P(k)`` and the dynamics are fpirhc's constraints ``c = 0``;
- the cost, exactly fpirhc's C + T + P: ``C(qN(k) - q_k)`` at k = 2..K, ``T(qN(K+1) - (q_K + dt v_K))`` at the
  last point, ``P(F_k)`` at k < K. The stage-k cost reads the parameters ``p_k = (qN(k), w_k)`` with w_k = 0 at
  k = 0, 1 (P(0) and P(1) are fixed by the state) and 1 after; the terminal cost reads ``(qN(K), qN(K+1))``.

The start point is fpirhc's (and IPOPT's): q = nominal, F = 0, the velocities the differences of those points.
This module needs only numpy and CasADi (absolute imports, no fpirhc.bench): the acados worker, which runs in a
Python 3.12 environment of its own with fpirhc's numba kernels switched off, loads it by its file path.
"""
from __future__ import annotations

import numpy as np

from fpirhc.method import _ipopt

__all__ = ["dynamics", "stage_cost", "terminal_cost", "stage_parameters", "initial_states", "forces"]


def dynamics(params, dt, x, u, D):
    """x_{k+1} of one explicit-Euler step of the model (CasADi vertcat) from x = (q, v) and u = F."""
    ca = _ipopt.ca
    q, v = [x[j] for j in range(D)], [x[D + j] for j in range(D)]
    r = _ipopt._vdp_response(params, q, v, [u[j] for j in range(D)])
    return ca.vertcat(*[q[j] + dt * v[j] for j in range(D)], *[v[j] + dt * r[j] for j in range(D)])


def stage_cost(costs, x, u, p, D):
    """Stage cost at k < K: ``w_k C(qN(k) - q_k) + P(F_k)`` with p = (qN(k) (D), w_k)."""
    out = 0
    for j in range(D):
        out = out + p[D] * _ipopt._cost_expr(costs.C, p[j] - x[j]) + _ipopt._cost_expr(costs.P, u[j])
    return out


def terminal_cost(costs, dt, x, p, D):
    """Terminal cost at K: ``C(qN(K) - q_K) + T(qN(K+1) - (q_K + dt v_K))`` with p = (qN(K), qN(K+1))."""
    out = 0
    for j in range(D):
        out = out + _ipopt._cost_expr(costs.C, p[j] - x[j]) + _ipopt._cost_expr(costs.T, p[D + j] - x[j] - dt * x[D + j])
    return out


def stage_parameters(nominal, D):
    """(K, D + 1) stage parameters and (2 D,) terminal parameters of a nominal window (N, D)."""
    nominal = np.asarray(nominal, float)
    K = nominal.shape[0] - 2
    P = np.zeros((K, D + 1))
    P[:, :D] = nominal[:K]
    P[2:, D] = 1.0
    return P, np.concatenate([nominal[K], nominal[K + 1]])


def initial_states(z0, nominal, dt):
    """(K + 1, 2 D) states of the start point: points P = (q(t), q(t) + dt q'(t), qN(2..N-1)), v_k their differences."""
    z0, nominal = np.asarray(z0, float), np.asarray(nominal, float)
    pts = np.vstack([z0[0], z0[0] + dt * z0[1], nominal[2:]])
    K = nominal.shape[0] - 2
    return np.hstack([pts[:K + 1], (pts[1:] - pts[:-1]) / dt])


def forces(U):
    """fpirhc's force layout (D, K) from the inputs (K, D)."""
    return np.ascontiguousarray(np.asarray(U, float).T)

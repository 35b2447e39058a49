"""Exact second derivatives of the reduced horizon problem, in O(N): the stages of the shooting rule's Newton step.

The reduced cost ``phi(F) = cost(rollout(F), F)`` is a discrete-time optimal-control problem: stage i
(constraint i) maps the window of points ``x_i = (P(i), ..., P(i+n-1))`` (n D values, s-major) and the
force ``u_i = F(i)`` to the next window, whose newest point ``P(i+n)`` solves ``c(i) = 0``:

    P(i+n) = (f(z(i), F(i)) - sum_{s<n} S[n, s] P(i+s)) / S[n, n],   z_m(i) = sum_s S[m, s] P(i+s)

The Hessian of phi is ``Z^T W Z``, W the Hessian of the Lagrangian ``cost + lambda^T c`` with lambda from
the adjoint (:func:`fpirhc.method._horizon_kernels.multipliers_into`) and Z the sensitivity of the rollout.
Per stage, W has the blocks (the plant's second derivatives contracted with lambda(i), ``f2`` below)

    Lxx = -T^T (sum_j lambda_j d2r_j/dz2) T,   Lxu = -T^T (sum_j lambda_j d2r_j/dz dF),   Ruu = diag P''(F(i))

(T: window -> z; control-affine plants have no d2r/dF2) and the point costs C'' / T'' on the newest point.
:func:`stage_into` builds them; :func:`fpirhc.method._riccati_kernels.newton_step` solves ``H d = -grad phi``
by a backward Riccati recursion (the value function of the linear-quadratic subproblem: one D x D Cholesky
factorisation per stage, O(N) in all); :func:`hessian_vector` multiplies ``H v`` by a forward tangent and a
backward second-order adjoint (O(N); the dense H of :func:`reduced_hessian_into`, for the tests, is DK of them).

The recursion's inertia test and its convex damped model: :mod:`fpirhc.method._riccati_kernels`.

A plant's second derivatives are its *second plant function* (:data:`fpirhc.method.plant.PLANT2_SIGNATURE`):
``f2(z, F, p, w, hzz (n, D, n, D), hzF (n, D, D))`` writes ``sum_j w_j d2r_j/dz dz`` and ``.. /dz dF``.
"""
from __future__ import annotations

import numpy as np

from . import _horizon_kernels as hk
from ._compile import ipow, jit, jit_inline
from ._plant_functions import call_second
from .costs import cost_derivative

__all__ = ["cost_second", "hessian_workspace", "stage_into", "stage_arrays", "point_curvature", "tangent_into",
           "hessian_vector", "rollout_point", "reduced_hessian_into"]


@jit
def cost_second(e, cm, k, convex):
    """d2/de2 of :func:`fpirhc.method.costs.cost_value` (``cm[k] = [A, alpha, M, w, tamed]``, read in place); ``convex``: its
    non-negative part.

    With ``p = |e/A|^alpha``: ``w p''`` untamed, ``w (M p'' / (1 + M p) - (M p')^2 / (1 + M p)^2)`` tamed (the
    convex part drops the second term). For 1 <= alpha < 2 the curvature at e = 0 is infinite (alpha > 1)
    or a kink (alpha = 1); 0 is used there.
    """
    A, alpha, M, w = cm[k, 0], cm[k, 1], cm[k, 2], cm[k, 3]
    u = abs(e) / A
    if alpha < 2.0 and u == 0.0:
        p2 = 0.0
    else:
        p2 = alpha * (alpha - 1.0) * ipow(u, alpha - 2.0) / (A * A)
    if cm[k, 4] == 0.0:
        return w * p2
    um1 = ipow(u, alpha - 1.0)
    den = 1.0 + M * um1 * u
    if convex:
        return w * M * p2 / den
    p1 = alpha * um1 / A
    return w * (M * p2 / den - (M * p1 / den) ** 2)


@jit
def hessian_workspace(N, D, n):
    """Scratch of the stage blocks and the recursions (sizes for K = N - n stages, window of W = n D); 26 the
    nonzero pattern of a stage's a_i and b_i for the Riccati step (:func:`fpirhc.method._riccati_kernels.nonzeros`)."""
    K, W = N - n, n * D
    return (np.empty((n, D, n, D)), np.empty((n, D, D)),                                # 0-1 f2 outputs
            np.empty((W, W)), np.empty((W, D)), np.empty((W, W)), np.empty((W, D)),     # 2-5 Lxx, Lxu, -, P B (D > 2)
            np.empty((K, D, W)), np.empty((K, D, D)),                                   # 6-7 a_i, b_i
            np.empty((K, D, W)), np.empty((K, D)),                                      # 8-9 feedback, feed-forward
            np.empty((W, W)), np.empty(W), np.empty((W, W)), np.empty((D, W)),          # 10-13 P, p, PA, Qux
            np.empty((D, D)), np.empty((D, D)), np.empty(D),                            # 14-16 Quu, L, qu
            np.empty((K + 1, W)), np.empty(W), np.empty(D),                             # 17-19 dx, psi, lambda(i)
            np.empty(W), np.empty((D, D)), np.empty(D), np.empty(D), np.empty(W),       # 20-24 qx, Inv, e, col, nxt
            np.empty((D, D)), np.empty((W + D, D + 1), np.int64))                       # 25 Quu - floor I, 26 nonzeros


@jit_inline
def stage_into(H, f2, ws, hws, F, lam, i, convex):
    """The blocks of stage i at the points ws[0] (partials ws[7], ws[8]) into hws: Lxx, Lxu and the rows a_i,
    b_i of A_i, B_i (kept per stage for the forward pass).

    ``A`` and ``B`` map (window, force) perturbations to the next window: the window shifts by one point and
    the newest point is the linearised solution of c(i) = 0. So A is the shift (``A[r, r + D] = 1`` for the
    r < (n - 1) D rows of the older points) but in the newest point's D rows, ``a_i`` (D, n D), and B is zero
    but in those rows, ``b_i`` (D, D): only a_i and b_i are stored, and every product with A or B below
    skips the shift's zeros. The Riccati step's sums keep the order of the dense products (skipping exact zeros
    of a_i and b_i for D > 2); :func:`hessian_vector` (for the checks) groups its sums differently.
    ``convex``: Lxx = Lxu = 0 (f2 not called).
    """
    n, D = H[2].shape
    stage_arrays(H[1], H[4], H[6], f2, ws[0], ws[2], ws[3], ws[7], ws[8], hws[0], hws[1], hws[2], hws[3],
                 hws[6], hws[7], hws[19], F, lam, i, convex, n, D)


@jit_inline
def stage_arrays(p, S, E, f2, P, z, Fi, DZ, DF, hzz, hzF, Lxx, Lxu, As, Bs, lam_i, F, lam, i, convex, n, D):
    """:func:`stage_into` with the arrays passed one by one (a_i, b_i as As[i], Bs[i]) and the sizes n, D: the
    recursions over the stages take the arrays out of their tuples once, not per stage (each array taken out
    of a tuple, or a view such as As[i], costs two atomic reference-count updates), and their sizes may be
    compile-time constants (see :func:`fpirhc.method._riccati_kernels.newton_step`)."""
    K = F.size // D
    hk.state_from(S, E, hk._has_previous(E, n), P, i, z)  # forward differences only (b = 0: the optimizer refuses others here)
    for j in range(D):
        Fi[j] = F[j * K + i]
        lam_i[j] = lam[j * K + i] * E[0, j]  # the multiplier of the unweighted constraint
    if convex:
        Lxx[:, :] = 0.0
        Lxu[:, :] = 0.0
    else:
        call_second(f2, z, Fi, p, lam_i, hzz, hzF)
    if D > 2:
        _stage_rows(S, DZ, DF, hzz, hzF, Lxx, Lxu, As, Bs, i, convex, n, D)
        return
    # Lxx[(s,k),(t,l)] = -sum_{m,o} S[m,s] hzz[m,k,o,l] S[o,t] (S[m, s] = 0 for s > m)
    for s in range(n if not convex else 0):
        for k in range(D):
            for t in range(n):
                for l in range(D):
                    acc = 0.0
                    for m in range(s, n):
                        for o in range(t, n):
                            acc += S[m, s] * hzz[m, k, o, l] * S[o, t]
                    Lxx[s * D + k, t * D + l] = -acc
            for l in range(D):
                acc = 0.0
                for m in range(s, n):
                    acc += S[m, s] * hzF[m, k, l]
                Lxu[s * D + k, l] = -acc
    inv = 1.0 / S[n, n]  # a_i, b_i element by element: a slice assignment takes a view of the stage's block
    for j in range(D):
        for s in range(n):
            for k in range(D):
                acc = 0.0
                for m in range(s, n):
                    acc += DZ[i, j, m, k] * S[m, s]
                if k == j:
                    acc -= S[n, s]
                As[i, j, s * D + k] = acc * inv
        for k in range(D):
            Bs[i, j, k] = DF[i, j, k] * inv


@jit_inline
def _stage_rows(S, DZ, DF, hzz, hzF, Lxx, Lxu, As, Bs, i, convex, n, D):
    """:func:`stage_arrays`'s Lxx, Lxu, a_i, b_i for D > 2 with the sums' loops outside and the entries' inside,
    the innermost along a row of D (vectorised by the compiler): each entry gets the same terms in the same order
    as a sum per entry, so the same numbers, at about twice the speed for D = 16 (0.32 -> 0.15 ms of a Newton
    step at N = 40, noisy). The paper's D = 2 keeps its sums per entry, in registers (the row form looked up to
    10% slower there in a noisy comparison; not settled)."""
    for s in range(n if not convex else 0):
        for t in range(n):
            for k in range(D):
                for l in range(D):
                    Lxx[s * D + k, t * D + l] = 0.0
            for m in range(s, n):
                for o in range(t, n):
                    for k in range(D):
                        for l in range(D):
                            Lxx[s * D + k, t * D + l] += S[m, s] * hzz[m, k, o, l] * S[o, t]
            for k in range(D):
                for l in range(D):
                    Lxx[s * D + k, t * D + l] = -Lxx[s * D + k, t * D + l]
        for k in range(D):
            for l in range(D):
                Lxu[s * D + k, l] = 0.0
        for m in range(s, n):
            for k in range(D):
                for l in range(D):
                    Lxu[s * D + k, l] += S[m, s] * hzF[m, k, l]
        for k in range(D):
            for l in range(D):
                Lxu[s * D + k, l] = -Lxu[s * D + k, l]
    inv = 1.0 / S[n, n]
    for j in range(D):
        for s in range(n):
            for k in range(D):
                As[i, j, s * D + k] = 0.0
            for m in range(s, n):
                for k in range(D):
                    As[i, j, s * D + k] += DZ[i, j, m, k] * S[m, s]
            As[i, j, s * D + j] -= S[n, s]
            for k in range(D):
                As[i, j, s * D + k] = As[i, j, s * D + k] * inv
        for k in range(D):
            Bs[i, j, k] = DF[i, j, k] * inv


@jit
def point_curvature(cm, qN, n, P, pt, K, j, convex):
    """(d/dq, d2/dq2) of the cost (C, or T at the last point) of point pt, DoF j (d/dq = -d/de)."""
    row = 0 if pt - n < K - 1 else 1
    e = qN[pt, j] - P[pt, j]
    return -cost_derivative(e, cm, row), cost_second(e, cm, row, convex)


@jit_inline
def tangent_into(As, Bs, dx, v, i, K, D, W, last):
    """The forward tangent of stage i, ``dx[i + 1] = A_i dx[i] + B_i v_i`` (v_i = ``v[a K + i]``): the window shifts
    by one point (its ``last`` = (n - 1) D older entries) and the newest point's D entries are a_i dx[i] + b_i v_i.
    The Riccati step's forward pass (v the step d) and :func:`hessian_vector` (v the vector) share it; inlined
    (numba IR), so each caller runs the same operations as when it was written out in both."""
    for r in range(last):
        dx[i + 1, r] = dx[i, r + D]
    for j in range(D):
        acc = 0.0
        for c in range(W):
            acc += As[i, j, c] * dx[i, c]
        for a in range(D):
            acc += Bs[i, j, a] * v[a * K + i]
        dx[i + 1, last + j] = acc


@jit
def hessian_vector(H, f2, ws, hws, F, lam, v, out):
    """out = H v (D K), H the exact Hessian of the reduced cost at F (ws as for :func:`fpirhc.method._riccati_kernels.newton_step`).

    Forward tangent ``dx_{i+1} = A_i dx_i + B_i v_i``; backward second-order adjoint
    ``psi_i = A_i^T psi_{i+1} + Lxx dx_i + Lxu v_i (+ C'' on the newest point)``, ``(Hv)_i = Ruu v_i +
    Lxu^T dx_i + B_i^T psi_{i+1}``.
    """
    fixed, qN, cm = H[2], H[3], H[5]
    n, D = fixed.shape
    K = qN.shape[0] - n
    W = n * D
    Lxx, Lxu, As, Bs = hws[2], hws[3], hws[6], hws[7]
    dx, psi, nxt = hws[17], hws[18], hws[24]
    P = ws[0]
    last = (n - 1) * D
    dx[0, :] = 0.0
    for i in range(K):
        stage_into(H, f2, ws, hws, F, lam, i, False)
        tangent_into(As, Bs, dx, v, i, K, D, W, last)
    psi[:] = 0.0
    for j in range(D):
        psi[last + j] = point_curvature(cm, qN, n, P, n + K - 1, K, j, False)[1] * dx[K, last + j]
    for i in range(K - 1, -1, -1):
        stage_into(H, f2, ws, hws, F, lam, i, False)
        for a in range(D):
            acc = cost_second(F[a * K + i], cm, 2, False) * v[a * K + i]
            for c in range(W):
                acc += Lxu[c, a] * dx[i, c]
            for j in range(D):
                acc += Bs[i, j, a] * psi[last + j]
            out[a * K + i] = acc
        for c in range(W):
            acc = psi[c - D] if c >= D else 0.0
            for j in range(D):
                acc += As[i, j, c] * psi[last + j]
            for r in range(W):
                acc += Lxx[c, r] * dx[i, r]
            for a in range(D):
                acc += Lxu[c, a] * v[a * K + i]
            nxt[c] = acc
        if i >= 1:
            for j in range(D):
                nxt[last + j] += point_curvature(cm, qN, n, P, n + i - 1, K, j, False)[1] * dx[i, last + j]
        psi[:] = nxt


@jit
def rollout_point(H, F):
    """Workspaces and the unpolished feasible point of F (rollout, adjoint lambda) for the checks below."""
    fixed, qN = H[2], H[3]
    n, D = fixed.shape
    N = qN.shape[0]
    DK = D * (N - n)
    ws = hk.workspace(N, D, n)
    hws = hessian_workspace(N, D, n)
    x = np.empty(3 * DK)
    hk.feasible_into(H, ws, F, x, False, 0)
    return ws, hws, x[2 * DK:].copy()


@jit
def reduced_hessian_into(H, f2, F, Hout):
    """The dense exact Hessian (D K, D K) of the reduced cost at F, column by column (O(N^2); for checks)."""
    ws, hws, lam = rollout_point(H, F)
    DK = F.size
    e = np.zeros(DK)
    col = np.empty(DK)
    for c in range(DK):
        e[:] = 0.0
        e[c] = 1.0
        hessian_vector(H, f2, ws, hws, F, lam, e, col)
        Hout[:, c] = col

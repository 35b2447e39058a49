"""Exact second derivatives of the reduced horizon problem, in O(N): the shooting rule's Newton step.

The reduced cost ``phi(F) = cost(rollout(F), F)`` is a discrete-time optimal-control problem: stage i
(constraint i) maps the window of points ``x_i = (P(i), ..., P(i+n-1))`` (n D values, s-major) and the
force ``u_i = F(i)`` to the next window, whose newest point ``P(i+n)`` solves ``c(i) = 0``:

    P(i+n) = (f(z(i), F(i)) - sum_{s<n} S[n, s] P(i+s)) / S[n, n],   z_m(i) = sum_s S[m, s] P(i+s)

The Hessian of phi is ``Z^T W Z``, W the Hessian of the Lagrangian ``cost + lambda^T c`` with lambda from
the adjoint (:func:`fpirhc.method._horizon_kernels.multipliers_into`) and Z the sensitivity of the rollout.
Per stage, W has the blocks (the plant's second derivatives contracted with lambda(i), ``f2`` below)

    Lxx = -T^T (sum_j lambda_j d2r_j/dz2) T,   Lxu = -T^T (sum_j lambda_j d2r_j/dz dF),   Ruu = diag P''(F(i))

(T: window -> z; control-affine plants have no d2r/dF2) and the point costs C'' / T'' on the newest point.
:func:`stage_into` builds them; :func:`newton_step` solves ``H d = -grad phi`` by a backward Riccati
recursion (the value function of the linear-quadratic subproblem: one D x D Cholesky factorisation per
stage, O(N) in all); :func:`hessian_vector` multiplies ``H v`` by a forward tangent and a backward
second-order adjoint (O(N); the dense H of :func:`reduced_hessian_into`, for the tests, is DK of them).

Inertia: H is positive definite exactly when every stage's ``Quu = Ruu + B^T P B`` is (P the next value
Hessian), so the recursion itself tells whether the exact Newton step is a minimiser's step. Where it is
not (far from a minimum: the log-tamed costs are concave beyond their scale, lambda f'' is indefinite),
the step is taken on the *convex model* instead: each cost's curvature without its negative part
(``w M p'' / (1 + M p)`` of ``w log(1 + M p)``, p = |e/A|^alpha), no lambda f'' term, and ``mu I`` added to
every Quu (Levenberg-Marquardt damping). That model's reduced Hessian is ``H+ + mu I`` with H+ positive
semi-definite, so the step is a descent direction of length at most |grad phi| / mu, found in one more
O(N) pass: at most two passes per Newton step, never a sequence of factorisations with growing shifts.

A plant's second derivatives are its *second plant function* (:data:`fpirhc.method.plant.PLANT2_SIGNATURE`):
``f2(z, F, p, w, hzz (n, D, n, D), hzF (n, D, D))`` writes ``sum_j w_j d2r_j/dz dz`` and ``.. /dz dF``.
"""
from __future__ import annotations

import numpy as np

from . import _horizon_kernels as hk
from ._compile import cho_solve_n, cholesky_n, ipow, jit, jit_inline, symmetrise
from ._plant_functions import call_second
from .costs import cost_derivative

__all__ = ["cost_second", "hessian_workspace", "stage_into", "newton_step", "newton_step_sized", "hessian_vector",
           "reduced_hessian_into", "newton_direction_into"]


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
    """Scratch of the stage blocks and the recursions (sizes for K = N - n stages, window of W = n D)."""
    K, W = N - n, n * D
    return (np.empty((n, D, n, D)), np.empty((n, D, D)),                                # 0-1 f2 outputs
            np.empty((W, W)), np.empty((W, D)), np.empty((W, W)), np.empty((W, D)),     # 2-5 Lxx, Lxu, -, P B (D > 2)
            np.empty((K, D, W)), np.empty((K, D, D)),                                   # 6-7 a_i, b_i
            np.empty((K, D, W)), np.empty((K, D)),                                      # 8-9 feedback, feed-forward
            np.empty((W, W)), np.empty(W), np.empty((W, W)), np.empty((D, W)),          # 10-13 P, p, PA, Qux
            np.empty((D, D)), np.empty((D, D)), np.empty(D),                            # 14-16 Quu, L, qu
            np.empty((K + 1, W)), np.empty(W), np.empty(D),                             # 17-19 dx, psi, lambda(i)
            np.empty(W), np.empty((D, D)), np.empty(D), np.empty(D), np.empty(W),       # 20-24 qx, Inv, e, col, nxt
            np.empty((D, D)))                                                           # 25 Quu - floor I


@jit_inline
def stage_into(H, f2, ws, hws, F, lam, i, convex):
    """The blocks of stage i at the points ws[0] (partials ws[7], ws[8]) into hws: Lxx, Lxu and the rows a_i,
    b_i of A_i, B_i (kept per stage for the forward pass).

    ``A`` and ``B`` map (window, force) perturbations to the next window: the window shifts by one point and
    the newest point is the linearised solution of c(i) = 0. So A is the shift (``A[r, r + D] = 1`` for the
    r < (n - 1) D rows of the older points) but in the newest point's D rows, ``a_i`` (D, n D), and B is zero
    but in those rows, ``b_i`` (D, D): only a_i and b_i are stored, and every product with A or B below
    skips the shift's zeros. :func:`newton_step`'s sums keep the order of the dense products, so its numbers
    are theirs; :func:`hessian_vector` (for the checks) groups its sums differently.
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
    compile-time constants (see :func:`newton_step`)."""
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


@jit
def _point_curvature(cm, qN, n, P, pt, K, j, convex):
    """(d/dq, d2/dq2) of the cost (C, or T at the last point) of point pt, DoF j (d/dq = -d/de)."""
    row = 0 if pt - n < K - 1 else 1
    e = qN[pt, j] - P[pt, j]
    return -cost_derivative(e, cm, row), cost_second(e, cm, row, convex)


@jit
def newton_step(H, f2, ws, hws, F, lam, tau, mu, convex, d):
    """:func:`newton_step_sized`, compiled for the window (n, D) = (2, 2) of the paper's plant (two
    oscillators, every scenario's), generic otherwise.

    A stage's blocks are n D x n D and D x D, a few entries each: compiled for sizes only known at run time,
    the loops over them cost more than their arithmetic (fig9's horizon at N = 40 (n = 2, D = 2): 33 us
    per step generic, 20 us sized). The sized code does the same operations in the same order, so its
    step is the generic one bit for bit (tests/test_hessian.py checks it). Each sized copy costs about 30 s
    of a cold compile (a first shooting solve: 62 s -> 94 s), so only the paper's window has one.
    """
    n, D = H[2].shape
    if n == 2 and D == 2:
        return newton_step_sized(H, f2, ws, hws, F, lam, tau, mu, convex, d, (0, 0), (0, 0))
    return newton_step_sized(H, f2, ws, hws, F, lam, tau, mu, convex, d, (), ())


@jit_inline
def _sizes(fixed, nt, dt):
    """(n, D): the lengths of the size tokens nt, dt (compile-time constants) when given, else fixed's shape."""
    if len(nt) > 0:
        return len(nt), len(dt)
    return fixed.shape[0], fixed.shape[1]


@jit
def newton_step_sized(H, f2, ws, hws, F, lam, tau, mu, convex, d, nt, dt):
    """The Newton step d (D K) of the reduced cost at the forces F (multipliers lam) by the Riccati recursion.

    ``nt``, ``dt``: size tokens, tuples of length n and D (numba compiles one version per pair of tuple types,
    with the sizes as constants), or () and () for the plant's sizes read at run time.

    ws must hold the points and partials of F's rollout (as after :func:`_horizon_kernels.feasible_into`).
    ``convex`` False: the exact Hessian; returns -1 (d not set) as soon as a stage's Quu is not positive
    definite with a margin (smallest Cholesky pivot^2 >= ``tau`` max |diag Quu|). ``convex`` True: the convex
    model with ``mu I`` added to every Quu (see the module docstring). ``tau`` < 0: the exact Hessian whatever
    its inertia (d = -H^-1 grad phi when no Quu is singular; for the tests). Returns 0 on success.
    """
    fixed, qN, cm = H[2], H[3], H[5]
    n, D = _sizes(fixed, nt, dt)
    K = qN.shape[0] - n
    W = n * D
    Lxx, Lxu, PB = hws[2], hws[3], hws[5]
    As, Bs, Kf, kf = hws[6], hws[7], hws[8], hws[9]
    Pm, pv, PA, Qux, Quu, L, qu = hws[10], hws[11], hws[12], hws[13], hws[14], hws[15], hws[16]
    qx, Inv, e, col, Qs = hws[20], hws[21], hws[22], hws[23], hws[25]
    P = ws[0]
    last = (n - 1) * D
    Pm[:, :] = 0.0
    pv[:] = 0.0
    for j in range(D):
        g1, g2 = _point_curvature(cm, qN, n, P, n + K - 1, K, j, convex)
        Pm[last + j, last + j] = g2
        pv[last + j] = g1
    p, S, E = H[1], H[4], H[6]
    z, Fi, DZ, DF, hzz, hzF, lam_i = ws[2], ws[3], ws[7], ws[8], hws[0], hws[1], hws[19]
    for i in range(K - 1, -1, -1):
        stage_arrays(p, S, E, f2, P, z, Fi, DZ, DF, hzz, hzF, Lxx, Lxu, As, Bs, lam_i, F, lam, i, convex, n, D)
        # PA = P A; Qxx = A^T P A + Lxx (into Lxx); Qux = B^T P A + Lxu^T; Quu = B^T P B + Ruu; qx, qu (A: the
        # shift but in the rows a_i of the newest point, B: the rows b_i; see stage_into)
        for r in range(W):
            for c in range(W):
                acc = Pm[r, c - D] if c >= D else 0.0
                for j in range(D):
                    acc += Pm[r, last + j] * As[i, j, c]
                PA[r, c] = acc
        for r in range(W):
            for c in range(W):
                acc = PA[r - D, c] if r >= D else 0.0
                for j in range(D):
                    acc += As[i, j, r] * PA[last + j, c]
                Lxx[r, c] += acc
            acc = pv[r - D] if r >= D else 0.0
            for j in range(D):
                acc += As[i, j, r] * pv[last + j]
            qx[r] = acc
        if D > 2:  # (P B)[j, b] once per stage, D^3, not per a (D^4); the same sums, so the same numbers. The
            # paper's window (D = 2, a compile-time constant there) keeps its unrolled loops below as they were
            for j in range(D):
                for b in range(D):
                    bt = 0.0
                    for jj in range(D):
                        bt += Pm[last + j, last + jj] * Bs[i, jj, b]
                    PB[j, b] = bt
        for a in range(D):
            for c in range(W):
                acc = Lxu[c, a]
                for j in range(D):
                    acc += Bs[i, j, a] * PA[last + j, c]
                Qux[a, c] = acc
            for b in range(D):
                acc = 0.0
                for j in range(D):
                    if D > 2:
                        bt = PB[j, b]
                    else:
                        bt = 0.0
                        for jj in range(D):
                            bt += Pm[last + j, last + jj] * Bs[i, jj, b]
                    acc += Bs[i, j, a] * bt
                Quu[a, b] = acc
            Quu[a, a] += cost_second(F[a * K + i], cm, 2, convex) + (mu if convex else 0.0)
            acc = cost_derivative(F[a * K + i], cm, 2)
            for j in range(D):
                acc += Bs[i, j, a] * pv[last + j]
            qu[a] = acc
        scale = symmetrise(Quu, D)
        # Inv = Quu^-1 (Cholesky; the exact model gives up on a Quu that is not positive definite)
        if tau < 0.0:
            Inv[:, :] = np.linalg.inv(Quu)
        else:
            for a in range(D):
                for b in range(D):
                    Qs[a, b] = Quu[a, b] - (tau * scale if a == b else 0.0)
            if not (cholesky_n(Qs, L, D) and cholesky_n(Quu, L, D)):
                if not convex:
                    return -1
                for a in range(D):  # round-off in a positive semi-definite model: the relative floor
                    Quu[a, a] += tau * scale + 1e-300
                cholesky_n(Quu, L, D)
            for c in range(D):
                for a in range(D):
                    e[a] = 1.0 if a == c else 0.0
                cho_solve_n(L, e, col, D)
                for a in range(D):
                    Inv[a, c] = col[a]
        for a in range(D):
            for c in range(W):
                acc = 0.0
                for b in range(D):
                    acc -= Inv[a, b] * Qux[b, c]
                Kf[i, a, c] = acc
            acc = 0.0
            for b in range(D):
                acc -= Inv[a, b] * qu[b]
            kf[i, a] = acc
        # P = Qxx + Qux^T Kf, p = qx + Qux^T kf; then the cost of the window's newest point (free for i >= 1)
        for r in range(W):
            for c in range(W):
                acc = Lxx[r, c]
                for a in range(D):
                    acc += Qux[a, r] * Kf[i, a, c]
                Pm[r, c] = acc
            acc = qx[r]
            for a in range(D):
                acc += Qux[a, r] * kf[i, a]
            pv[r] = acc
        symmetrise(Pm, W)
        if i >= 1:
            for j in range(D):
                g1, g2 = _point_curvature(cm, qN, n, P, n + i - 1, K, j, convex)
                Pm[last + j, last + j] += g2
                pv[last + j] += g1
    # forward: dx_0 = 0, d_i = k_i + K_i dx_i, dx_{i+1} = A_i dx_i + B_i d_i
    dx = hws[17]
    dx[0, :] = 0.0
    for i in range(K):
        for a in range(D):
            acc = kf[i, a]
            for c in range(W):
                acc += Kf[i, a, c] * dx[i, c]
            d[a * K + i] = acc
        for r in range(last):
            dx[i + 1, r] = dx[i, r + D]
        for j in range(D):
            acc = 0.0
            for c in range(W):
                acc += As[i, j, c] * dx[i, c]
            for a in range(D):
                acc += Bs[i, j, a] * d[a * K + i]
            dx[i + 1, last + j] = acc
    return 0


@jit
def hessian_vector(H, f2, ws, hws, F, lam, v, out):
    """out = H v (D K), H the exact Hessian of the reduced cost at F (ws as for :func:`newton_step`).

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
        for r in range(last):
            dx[i + 1, r] = dx[i, r + D]
        for j in range(D):
            acc = 0.0
            for c in range(W):
                acc += As[i, j, c] * dx[i, c]
            for a in range(D):
                acc += Bs[i, j, a] * v[a * K + i]
            dx[i + 1, last + j] = acc
    psi[:] = 0.0
    for j in range(D):
        psi[last + j] = _point_curvature(cm, qN, n, P, n + K - 1, K, j, False)[1] * dx[K, last + j]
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
                nxt[last + j] += _point_curvature(cm, qN, n, P, n + i - 1, K, j, False)[1] * dx[i, last + j]
        psi[:] = nxt


@jit
def _rollout_point(H, F):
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
    ws, hws, lam = _rollout_point(H, F)
    DK = F.size
    e = np.zeros(DK)
    col = np.empty(DK)
    for c in range(DK):
        e[:] = 0.0
        e[c] = 1.0
        hessian_vector(H, f2, ws, hws, F, lam, e, col)
        Hout[:, c] = col


@jit
def newton_direction_into(H, f2, F, tau, mu, convex, d, g, sized):
    """The step d of :func:`newton_step` (``sized`` False: its generic version) and the reduced gradient g at F
    (unpolished rollout); returns its code."""
    ws, hws, lam = _rollout_point(H, F)
    hk.force_grad_into(H, ws, F, lam, g)
    if sized:
        return newton_step(H, f2, ws, hws, F, lam, tau, mu, convex, d)
    return newton_step_sized(H, f2, ws, hws, F, lam, tau, mu, convex, d, (), ())

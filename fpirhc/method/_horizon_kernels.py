"""The horizon's math, written once for any plant of order n and D degrees of freedom, compiled.

Every kernel takes the horizon as a tuple ``H = (f, p, fixed, qN, S, cm, E)``: the plant function and its
parameters (:mod:`fpirhc.method.plant`), the n fixed points (n, D), the nominal at the N grid points (N, D),
the constraint's stencils S (n+1, n+1; lower triangular), the cost matrix cm (rows C, T, P of
:attr:`fpirhc.method.costs.PowerCost.row`) and the constraint's extras E (3, max(D, n+1)): row 0 the weight
w_j of constraint j (``constraint.scale``), row 1 the point before the horizon, row 2 the weight b_m of that
previous point P(i-1) in z_m (``constraint.velocity``; all zero for forward differences, and b_n = 0); and a
workspace ``ws`` from :func:`workspace`. Vectors are in the paper's layout (:mod:`fpirhc.method.horizon`):
``x = [q (D K), F (D K), lambda (D K)]``, j-major.

Constraint i (0-based, i < K) reads the points i..i+n (and i-1 when b is not zero):
``z_m(i) = sum_s S[m, s] P(i+s) + b_m P(i-1)`` (m < n) and ``c_j(i) = w_j (sum_s S[n, s] P_j(i+s) - f_j(z(i),
F(i)))``. The weight only rescales the multipliers at the optimum; it changes the iteration's path.
"""
from __future__ import annotations

import numpy as np

from ._compile import call_plant, call_plant_at, jit, jit_inline, matmul_into, solve_small
from .costs import cost_derivative, cost_value

__all__ = ["workspace", "horizon_state_into", "horizon_tuple",
           "state_from", "points_from", "grad_arrays", "grad_into", "grad_batch", "cost_of", "cost_batch", "differences_into", "rollout_into", "rollout_points",
           "multipliers_into", "multipliers_at", "feasible_into", "reduced_cost", "force_grad_into", "grad_parts"]


@jit
def workspace(N, D, n):
    """(P, R, z, F, r, dz, dF, DZ, DF, Lz, g, c, dlt): the points, the response at each constraint, one
    evaluation's scratch, the partials at each constraint (of the last rollout or gradient: both evaluate the
    plant there), the adjoint sums, a gradient row and two D-vectors."""
    K = N - n
    return (np.empty((N, D)), np.empty((K, D)), np.empty((n, D)), np.empty(D), np.empty(D), np.empty((D, n, D)),
            np.empty((D, D)), np.empty((K, D, n, D)), np.empty((K, D, D)), np.zeros((K, n, D)),
            np.empty(3 * D * K), np.empty(D), np.empty(D))


@jit
def horizon_state_into(Fm, Etpl, start, hdt, fixed, E):
    """What a horizon's state ``start`` (n, D) fixes on a grid of spacing ``hdt``: the n fixed points
    ``P(1+s) = sum_m Fm[s, m] z_m`` into ``fixed``, and the extras E: ``Etpl`` with row 1 the point before the
    window, ``q(t) - hdt q'(t)`` (q(t) for a first-order plant)."""
    n, D = start.shape
    matmul_into(Fm, start, fixed)
    E[:, :] = Etpl
    for j in range(D):
        E[1, j] = start[0, j] - hdt * start[1, j] if n >= 2 else start[0, j]


@jit
def horizon_tuple(f, p, cm, S, Fm, Etpl, start, hdt, nominal, fixed, E):
    """The horizon H at state ``start`` on a grid of spacing ``hdt`` (:func:`horizon_state_into`)."""
    horizon_state_into(Fm, Etpl, start, hdt, fixed, E)
    return (f, p, fixed, nominal, S, cm, E)


@jit_inline
def _state_at(P, S, i, z):
    """z_m(i) = sum_{s <= m} S[m, s] P(i+s), m < n."""
    n, D = z.shape
    for m in range(n):
        for j in range(D):
            acc = 0.0
            for s in range(m + 1):
                acc += S[m, s] * P[i + s, j]
            z[m, j] = acc


@jit_inline
def _has_previous(E, n):
    """True when the state reads the point before the constraint's window (b not all zero)."""
    for m in range(n):
        if E[2, m] != 0.0:
            return True
    return False


@jit_inline
def state_from(S, E, back, P, i, z):
    """z(i) of constraint i at the points P: :func:`_state_at` plus (``back``: the state reads the point before
    the window) ``b_m P(i-1)`` (E[1] for i = 0)."""
    n, D = z.shape
    _state_at(P, S, i, z)
    if back:
        for m in range(n):
            b = E[2, m]
            if b != 0.0:
                for j in range(D):
                    z[m, j] += b * (P[i - 1, j] if i > 0 else E[1, j])


@jit_inline
def points_from(fixed, x, P):
    """The N points P: the n fixed ones, then the free ones of x's q block."""
    n, D = fixed.shape
    K = P.shape[0] - n
    for j in range(D):
        for i in range(n):
            P[i, j] = fixed[i, j]
        for i in range(K):
            P[n + i, j] = x[j * K + i]


@jit_inline
def grad_parts(H, ws, x, g, replant, rows, points):
    """grad Psi at x into g, in two passes: the plant at each constraint (kept in ws: R, DZ, DF), then each
    row from the constraints it reads. The masks (None: all) say which constraints' plant is evaluated again
    (``replant``; the others keep ws's partials), which constraints' rows (``rows``: the lambda block c(i) and
    the F block ``P'(F(i)) - lambda(i)^T dr/dF``) and which free points' q rows (``points``) are assembled;
    what :func:`fpirhc.method._jacobian_kernels.jacobian_into` needs to compute only what a perturbation
    reaches, with the same numbers."""
    f, p, fixed, qN, S, cm, E = H
    grad_arrays(f, p, fixed, qN, S, cm, E, ws[0], ws[1], ws[2], ws[3], ws[7], ws[8], x, g, replant, rows, points)


@jit_inline
def grad_arrays(f, p, fixed, qN, S, cm, E, P, R, z, Fi, GZ, GF, x, g, replant, rows, points):
    """:func:`grad_parts` with the horizon and the workspace's arrays passed one by one: a loop that evaluates
    gradients (the forward-difference J) takes them out of their tuples once; each array taken out of a tuple
    inside the loop costs two atomic reference-count updates per pass."""
    n, D = fixed.shape
    N = qN.shape[0]
    K = N - n
    DK = D * K
    back = _has_previous(E, n)
    points_from(fixed, x, P)
    for i in range(K):
        if replant is None or replant[i]:
            state_from(S, E, back, P, i, z)
            for j in range(D):
                Fi[j] = x[DK + j * K + i]
            call_plant_at(f, z, Fi, p, R, GZ, GF, i)
    for i in range(K):
        if rows is None or rows[i]:
            for j in range(D):
                dn = 0.0
                for s in range(n + 1):
                    dn += S[n, s] * P[i + s, j]
                g[2 * DK + j * K + i] = E[0, j] * (dn - R[i, j])
                acc = cost_derivative(x[DK + j * K + i], cm, 2)
                for l in range(D):
                    acc -= x[2 * DK + l * K + i] * E[0, l] * GF[i, l, j]
                g[DK + j * K + i] = acc
    for pt in range(n, N):
        if points is None or points[pt]:
            for k in range(D):
                acc = 0.0
                # constraint i reads P(i+s), s = pt - i: w = wlam_k S[n, s] - sum_{j, m} wlam_j dr_j/dz_mk S[m, s]
                for i in range(max(0, pt - n), min(K - 1, pt) + 1):
                    s = pt - i
                    lam_k = x[2 * DK + k * K + i] * E[0, k]
                    w = lam_k * S[n, s]
                    for m in range(s, n):
                        Lm = 0.0
                        for j in range(D):
                            Lm += x[2 * DK + j * K + i] * E[0, j] * GZ[i, j, m, k]
                        w -= Lm * S[m, s]
                    acc += w
                i = pt + 1
                if back and i < K:  # constraint pt + 1 reads pt as the point before its window, through b_m
                    w = 0.0
                    for m in range(n):
                        Lm = 0.0
                        for j in range(D):
                            Lm += x[2 * DK + j * K + i] * E[0, j] * GZ[i, j, m, k]
                        w -= Lm * E[2, m]
                    acc += w
                e = qN[pt, k] - P[pt, k]
                g[k * K + pt - n] = acc - cost_derivative(e, cm, 0 if pt - n < K - 1 else 1)


@jit
def grad_into(H, ws, x, g):
    """grad Psi at x into g: the q block, the F block ``P'(F) - lambda^T dr/dF`` and the lambda block c
    (:func:`grad_parts`, every constraint and row)."""
    grad_parts(H, ws, x, g, None, None, None)


@jit
def grad_batch(H, X, G):
    """grad Psi of each row of X (B, nx) into G."""
    fixed, qN = H[2], H[3]
    ws = workspace(qN.shape[0], fixed.shape[1], fixed.shape[0])
    for b in range(X.shape[0]):
        grad_into(H, ws, X[b], G[b])


@jit
def _cost_qF(cm, qN, n, q_of, F):
    """C + T + P for the optimised points ``q_of`` (N, D; rows n.. used) and forces F (D K)."""
    N, D = qN.shape
    K = N - n
    total = 0.0
    for j in range(D):
        for i in range(K):
            total += cost_value(qN[n + i, j] - q_of[n + i, j], cm, 0 if i < K - 1 else 1)
            total += cost_value(F[j * K + i], cm, 2)
    return total


@jit
def cost_of(H, ws, x):
    """C + T + P at x (Psi without the Lagrange term)."""
    fixed, qN, cm = H[2], H[3], H[5]
    P = ws[0]
    points_from(H[2], x, P)
    D, n = fixed.shape[1], fixed.shape[0]
    K = qN.shape[0] - n
    return _cost_qF(cm, qN, n, P, x[D * K:2 * D * K])


@jit
def cost_batch(H, X, out):
    fixed, qN = H[2], H[3]
    ws = workspace(qN.shape[0], fixed.shape[1], fixed.shape[0])
    for b in range(X.shape[0]):
        out[b] = cost_of(H, ws, X[b])


@jit
def differences_into(P, S, out):
    """Forward differences ``Delta^m q(i) / dt^m`` (m = 0..n) of the points P (N, D) at i < K: out (K, n+1, D)."""
    K, n1, D = out.shape
    for i in range(K):
        for m in range(n1):
            for j in range(D):
                acc = 0.0
                for s in range(m + 1):
                    acc += S[m, s] * P[i + s, j]
                out[i, m, j] = acc


@jit_inline
def rollout_into(H, ws, F, start):
    """The points P (ws[0]) on which every constraint holds for the forces F (D K): the model's Euler recursion.

    c(i) = 0 is linear in the newest point P(i+n) (coefficient S[n, n]); the partials at every constraint are
    kept in ws (DZ, DF) for the adjoint. ``start`` > 0 keeps P[:start + n], DZ[:start], DF[:start] as they are
    (the points before constraint ``start`` do not depend on F[.., start:]).
    """
    f, p, fixed, qN, S = H[0], H[1], H[2], H[3], H[4]
    P, z, Fi, r, dz, dF, DZ, DF = ws[0], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7], ws[8]
    E = H[6]
    n, D = fixed.shape
    K = qN.shape[0] - n
    back = _has_previous(E, n)
    if start == 0:
        P[:n, :] = fixed
    for i in range(start, K):
        state_from(S, E, back, P, i, z)
        for j in range(D):
            Fi[j] = F[j * K + i]
        call_plant(f, z, Fi, p, r, dz, dF)
        DZ[i] = dz
        DF[i] = dF
        for j in range(D):
            acc = r[j]
            for s in range(n):
                acc -= S[n, s] * P[i + s, j]
            P[i + n, j] = acc / S[n, n]


@jit
def rollout_points(H, F, out):
    """The N points of :func:`rollout_into` from the fixed points, into out (N, D), in a workspace of its own:
    a workspace made in Python (13 arrays returned from a kernel) costs more than a short horizon's rollout."""
    fixed, qN = H[2], H[3]
    ws = workspace(qN.shape[0], fixed.shape[1], fixed.shape[0])
    rollout_into(H, ws, F, 0)
    out[:, :] = ws[0]


@jit
def multipliers_into(H, ws, lam):
    """The lambda (D K) that zeroes the q block of grad Psi at the points ws[0] with the partials ws[7]: the
    adjoint equations, by back-substitution from the last point (lambda(i) enters point i+n with S[n, n])."""
    fixed, qN, S, cm, E = H[2], H[3], H[4], H[5], H[6]
    P, DZ, Lz = ws[0], ws[7], ws[9]
    n, D = fixed.shape
    K = qN.shape[0] - n
    back = _has_previous(E, n)
    for i in range(K - 1, -1, -1):
        pt = i + n
        for k in range(D):
            acc = cost_derivative(qN[pt, k] - P[pt, k], cm, 0 if i < K - 1 else 1)
            for s in range(n):  # constraints ii = pt - s > i touch point pt with stencil offset s
                ii = pt - s
                if ii < K:
                    acc -= lam[k * K + ii] * E[0, k] * S[n, s]
                    for m in range(s, n):
                        acc += Lz[ii, m, k] * S[m, s]
            if back and pt + 1 < K:  # and constraint pt + 1 through its previous point
                for m in range(n):
                    acc += Lz[pt + 1, m, k] * E[2, m]
            lam[k * K + i] = acc / S[n, n] / E[0, k]
        for m in range(n):  # Lz(i) = (w lam(i))^T dr/dz_m
            for k in range(D):
                acc = 0.0
                for j in range(D):
                    acc += lam[j * K + i] * E[0, j] * DZ[i, j, m, k]
                Lz[i, m, k] = acc


@jit
def _pack(H, P, F, x):
    fixed, qN = H[2], H[3]
    n, D = fixed.shape
    K = qN.shape[0] - n
    for j in range(D):
        for i in range(K):
            x[j * K + i] = P[n + i, j]
    x[D * K:2 * D * K] = F


@jit_inline
def _repartials(H, ws, x):
    """The partials DZ, DF at the points ws[0] and the forces of x (after the forces moved)."""
    f, p, fixed, qN, S, E = H[0], H[1], H[2], H[3], H[4], H[6]
    P, z, Fi, r, dz, dF, DZ, DF = ws[0], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7], ws[8]
    n, D = fixed.shape
    K = qN.shape[0] - n
    back = _has_previous(E, n)
    for i in range(K):
        state_from(S, E, back, P, i, z)
        for j in range(D):
            Fi[j] = x[D * K + j * K + i]
        call_plant(f, z, Fi, p, r, dz, dF)
        DZ[i] = dz
        DF[i] = dF


@jit
def multipliers_at(H, ws, x, lam):
    """The adjoint lambda (D K) at the points and forces of x (its lambda block is not read)."""
    points_from(H[2], x, ws[0])
    _repartials(H, ws, x)
    multipliers_into(H, ws, lam)


@jit
def feasible_into(H, ws, F, x, polish, start):
    """x on the constraint manifold for F (D K): q = rollout(F), lambda from the adjoint (F is not modified).

    ``polish`` removes the rollout's round-off in c as grad Psi sees it: one Newton step on c = 0 in F alone,
    ``F(i) += (dr/dF)^-1 c(i)`` (exact for a control-affine model), then the adjoint again at the new F.
    ``start`` as in :func:`rollout_into` (ws must then hold the rollout of forces equal to F before it).
    """
    fixed, qN = H[2], H[3]
    n, D = fixed.shape
    K = qN.shape[0] - n
    DK = D * K
    rollout_into(H, ws, F, start)
    _pack(H, ws[0], F, x)
    multipliers_into(H, ws, x[2 * DK:])
    if polish:
        g, c, dlt, DF = ws[10], ws[11], ws[12], ws[8]
        grad_into(H, ws, x, g)
        for i in range(K):
            for j in range(D):
                c[j] = g[2 * DK + j * K + i] / H[6][0, j]
            solve_small(DF[i], c, dlt)
            for j in range(D):
                x[DK + j * K + i] += dlt[j]
        _repartials(H, ws, x)
        multipliers_into(H, ws, x[2 * DK:])


@jit
def reduced_cost(H, ws, F):
    """``cost(rollout(F), F)``: C + T + P with the constraints eliminated."""
    fixed, qN, cm = H[2], H[3], H[5]
    rollout_into(H, ws, F, 0)
    return _cost_qF(cm, qN, fixed.shape[0], ws[0], F)


@jit
def force_grad_into(H, ws, F, lam, out):
    """The F block of grad Psi, ``P'(F) - lambda^T dr/dF``, with the partials ws[8] of the last rollout."""
    fixed, qN, cm, E = H[2], H[3], H[5], H[6]
    DF = ws[8]
    n, D = fixed.shape
    K = qN.shape[0] - n
    for j in range(D):
        for i in range(K):
            acc = cost_derivative(F[j * K + i], cm, 2)
            for l in range(D):
                acc -= lam[l * K + i] * E[0, l] * DF[i, l, j]
            out[j * K + i] = acc

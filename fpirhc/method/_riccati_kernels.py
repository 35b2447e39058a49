"""The shooting rule's Newton step: a backward Riccati recursion over the stages of the reduced horizon problem.

The stages' blocks (Lxx, Lxu, the newest point's rows a_i, b_i of A_i, B_i) come from
:func:`fpirhc.method._hessian_kernels.stage_arrays`; :func:`newton_step` solves ``H d = -grad phi`` with them by
the value function of the linear-quadratic subproblem (one D x D Cholesky factorisation per stage, O(N) in all)
and a forward pass.

Inertia: H is positive definite exactly when every stage's ``Quu = Ruu + B^T P B`` is (P the next value
Hessian), so the recursion itself tells whether the exact Newton step is a minimiser's step. Where it is
not (far from a minimum: the log-tamed costs are concave beyond their scale, lambda f'' is indefinite),
the step is taken on the *convex model* instead: each cost's curvature without its negative part
(``w M p'' / (1 + M p)`` of ``w log(1 + M p)``, p = |e/A|^alpha), no lambda f'' term, and ``mu I`` added to
every Quu (Levenberg-Marquardt damping). That model's reduced Hessian is ``H+ + mu I`` with H+ positive
semi-definite, so the step is a descent direction of length at most |grad phi| / mu, found in one more
O(N) pass: at most two passes per Newton step, never a sequence of factorisations with growing shifts (the
default, ``optimizer.indefinite=convex``). The exact model takes a shift too: ``mu`` > 0 with ``convex`` False
adds mu I to every stage's Quu, which is the exact reduced Hessian plus mu I (Ruu is the F-block's own curvature,
so the linear-quadratic subproblem's cost gains mu |dF|^2 / 2); ``optimizer.indefinite=shift`` retries a refused
exact step that way with growing mu (IPOPT's inertia correction; see :func:`fpirhc.method._solver_kernels.solve_shooting`).

Structure (D > 2): a_i's row j reads only the points' DoFs that r_j depends on (a chain: j - 1, j, j + 1), and
b_i = dr/dF / S[n, n] is diagonal for every plant of the package, so the products with A and B run over the
nonzero entries only (:func:`nonzeros`, per stage; the order of the dense sums kept, so skipping the exact zeros
changes no number), and P, symmetric, is formed as its lower half: O(n^2 D^2 nnz + 5 D^3) per stage instead of
O(19 D^3) for n = 2 (see docs/DESIGN.md, section 7). The paper's window (n, D) = (2, 2) keeps its dense loops.
"""
from __future__ import annotations

import numpy as np

from . import _horizon_kernels as hk
from ._compile import cho_solve_n, cholesky_n, jit, jit_fma, jit_inline, symmetrise
from ._hessian_kernels import cost_second, point_curvature, rollout_point, stage_arrays, tangent_into
from .costs import cost_derivative

__all__ = ["newton_step", "newton_step_sized", "nonzeros", "newton_direction_into"]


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


@jit_inline
def nonzeros(As, Bs, i, nz, D, W):
    """Where stage i's a_i (As[i], D x W) and b_i (Bs[i], D x D) are not zero, into nz (W + D, D + 1): for a_i's
    column c, ``nz[c, 0]`` rows, ascending, in ``nz[c, 1:]``; for b_i's column a, likewise in ``nz[W + a]`` (a
    non-finite entry counts as nonzero, so it reaches the step as in the dense sums)."""
    for c in range(W):
        cnt = 0
        for j in range(D):
            if As[i, j, c] != 0.0:
                cnt += 1
                nz[c, cnt] = j
        nz[c, 0] = cnt
    for a in range(D):
        cnt = 0
        for j in range(D):
            if Bs[i, j, a] != 0.0:
                cnt += 1
                nz[W + a, cnt] = j
        nz[W + a, 0] = cnt


@jit_inline
def _factor(Quu, Qs, L, Inv, e, col, D, tau, convex, invert):
    """Symmetrise Quu and factor it (Cholesky into L, or with ``tau`` < 0 its inverse by LU into Inv, whatever its
    inertia); False when the exact model (not ``convex``) finds Quu not positive definite with the margin tau.
    ``invert``: also Inv = Quu^-1 from the factor (the paper's window; D > 2 solves with L instead)."""
    scale = symmetrise(Quu, D)
    if tau < 0.0:
        Inv[:, :] = np.linalg.inv(Quu)
        return True
    for a in range(D):
        for b in range(D):
            Qs[a, b] = Quu[a, b] - (tau * scale if a == b else 0.0)
    if not (cholesky_n(Qs, L, D) and cholesky_n(Quu, L, D)):
        if not convex:
            return False
        for a in range(D):  # round-off in a positive semi-definite model: the relative floor
            Quu[a, a] += tau * scale + 1e-300
        cholesky_n(Quu, L, D)
    if invert:
        for c in range(D):
            for a in range(D):
                e[a] = 1.0 if a == c else 0.0
            cho_solve_n(L, e, col, D)
            for a in range(D):
                Inv[a, c] = col[a]
    return True


@jit_inline
def _stage_dense(Pm, pv, As, Bs, i, PA, Lxx, Lxu, qx, Qux, Quu, qu, Kf, kf, L, Inv, Qs, e, col, F, cm, tau, mu,
                 convex, D, W):
    """Stage i of the recursion for the paper's window (D <= 2, compiled with the sizes as constants): the dense
    products, Quu^-1, the gains Kf, kf and the value function's P (full, then symmetrised), p into Pm, pv.
    False when the exact model gives up (see :func:`_factor`). (At most 30 arguments: CPython compiles a call with
    more as one with ``*args``, which numba does not inline.)"""
    K, last = F.size // D, W - D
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
    for a in range(D):
        for c in range(W):
            acc = Lxu[c, a]
            for j in range(D):
                acc += Bs[i, j, a] * PA[last + j, c]
            Qux[a, c] = acc
        for b in range(D):
            acc = 0.0
            for j in range(D):
                bt = 0.0
                for jj in range(D):
                    bt += Pm[last + j, last + jj] * Bs[i, jj, b]
                acc += Bs[i, j, a] * bt
            Quu[a, b] = acc
        Quu[a, a] += cost_second(F[a * K + i], cm, 2, convex) + mu
        acc = cost_derivative(F[a * K + i], cm, 2)
        for j in range(D):
            acc += Bs[i, j, a] * pv[last + j]
        qu[a] = acc
    if not _factor(Quu, Qs, L, Inv, e, col, D, tau, convex, True):
        return False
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
    # P = Qxx + Qux^T Kf, p = qx + Qux^T kf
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
    return True


@jit_fma
def _stage_sparse(Pm, pv, As, Bs, i, nz, M, Lxx, Lxu, qx, PB, Qux, Quu, qu, Kf, kf, L, Inv, Qs, e, col, F, cm, tau, mu,
                  convex, D, W):
    """Stage i of the recursion for D > 2: :func:`_stage_dense`'s quantities over the nonzero entries of a_i and b_i
    (:func:`nonzeros`), the gains by substitution with Quu's Cholesky factor, P's lower half (mirrored; P stays
    exactly symmetric, which M = A^T P = (P A)^T uses). The inner loops run along rows of W entries. Compiled on its
    own with fused multiply-adds (:data:`fpirhc.method._compile.jit_fma`; not inlined, so the paper's window keeps
    its rounding); the call per stage passes its arrays as borrowed references."""
    K, last = F.size // D, W - D
    for c in range(W):  # M = A^T P: row c is P's row c - D (the shift) plus a_i's column c against P's newest rows
        for r in range(W):
            M[c, r] = Pm[c - D, r] if c >= D else 0.0
        acc = pv[c - D] if c >= D else 0.0
        for t in range(1, nz[c, 0] + 1):
            j = nz[c, t]
            w = As[i, j, c]
            for r in range(W):
                M[c, r] += w * Pm[last + j, r]
            acc += w * pv[last + j]
        qx[c] = acc
    for c in range(W):  # Qxx = M A + Lxx, its lower half (into Lxx)
        for r in range(c + 1):
            acc = M[c, r - D] if r >= D else 0.0
            for t in range(1, nz[r, 0] + 1):
                j = nz[r, t]
                acc += M[c, last + j] * As[i, j, r]
            Lxx[c, r] += acc
    for j in range(D):  # P B (the newest rows of P against b_i)
        for b in range(D):
            acc = 0.0
            for t in range(1, nz[W + b, 0] + 1):
                jj = nz[W + b, t]
                acc += Pm[last + j, last + jj] * Bs[i, jj, b]
            PB[j, b] = acc
    for a in range(D):  # Qux = B^T P A + Lxu^T ((P A)[x, c] = M[c, x]), Quu = B^T P B + Ruu, qu
        for c in range(W):
            acc = Lxu[c, a]
            for t in range(1, nz[W + a, 0] + 1):
                j = nz[W + a, t]
                acc += Bs[i, j, a] * M[c, last + j]
            Qux[a, c] = acc
        for b in range(D):
            acc = 0.0
            for t in range(1, nz[W + a, 0] + 1):
                j = nz[W + a, t]
                acc += Bs[i, j, a] * PB[j, b]
            Quu[a, b] = acc
        Quu[a, a] += cost_second(F[a * K + i], cm, 2, convex) + mu
        acc = cost_derivative(F[a * K + i], cm, 2)
        for t in range(1, nz[W + a, 0] + 1):
            j = nz[W + a, t]
            acc += Bs[i, j, a] * pv[last + j]
        qu[a] = acc
    if not _factor(Quu, Qs, L, Inv, e, col, D, tau, convex, False):
        return False
    if tau < 0.0:  # Kf = -Quu^-1 Qux, kf = -Quu^-1 qu with the inverse (the tests' uncorrected step)
        for a in range(D):
            for c in range(W):
                Kf[i, a, c] = 0.0
            acc = 0.0
            for b in range(D):
                w = Inv[a, b]
                for c in range(W):
                    Kf[i, a, c] -= w * Qux[b, c]
                acc -= w * qu[b]
            kf[i, a] = acc
    else:  # L L^T Kf = -Qux row by row: forward, then back substitution; kf likewise
        for a in range(D):
            for c in range(W):
                Kf[i, a, c] = -Qux[a, c]
            for b in range(a):
                w = L[a, b]
                for c in range(W):
                    Kf[i, a, c] -= w * Kf[i, b, c]
            w = L[a, a]
            for c in range(W):
                Kf[i, a, c] = Kf[i, a, c] / w
        for a in range(D - 1, -1, -1):
            for b in range(a + 1, D):
                w = L[b, a]
                for c in range(W):
                    Kf[i, a, c] -= w * Kf[i, b, c]
            w = L[a, a]
            for c in range(W):
                Kf[i, a, c] = Kf[i, a, c] / w
        for a in range(D):
            e[a] = -qu[a]
        cho_solve_n(L, e, col, D)
        for a in range(D):
            kf[i, a] = col[a]
    for r in range(W):  # P = Qxx + Qux^T Kf (lower half, then mirrored), p = qx + Qux^T kf
        for c in range(r + 1):
            Pm[r, c] = Lxx[r, c]
        acc = qx[r]
        for a in range(D):
            w = Qux[a, r]
            for c in range(r + 1):
                Pm[r, c] += w * Kf[i, a, c]
            acc += w * kf[i, a]
        pv[r] = acc
    for r in range(W):
        for c in range(r):
            Pm[c, r] = Pm[r, c]
    return True


@jit
def newton_step_sized(H, f2, ws, hws, F, lam, tau, mu, convex, d, nt, dt):
    """The Newton step d (D K) of the reduced cost at the forces F (multipliers lam) by the Riccati recursion.

    ``nt``, ``dt``: size tokens, tuples of length n and D (numba compiles one version per pair of tuple types,
    with the sizes as constants), or () and () for the plant's sizes read at run time.

    ws must hold the points and partials of F's rollout (as after :func:`_horizon_kernels.feasible_into`).
    ``convex`` False: the exact Hessian plus ``mu I`` (mu = 0: the exact Hessian itself, the same numbers as
    before mu applied to it: x + 0.0 is x); returns -1 (d not set) as soon as a stage's Quu (then holding that
    stage's symmetrised Quu) is not positive definite with a margin (smallest Cholesky pivot^2 >= ``tau``
    max |diag Quu|). ``convex`` True: the convex model with ``mu I`` added to every Quu (see the module docstring). ``tau`` < 0: the exact Hessian whatever
    its inertia (d = -H^-1 grad phi when no Quu is singular; for the tests). Returns 0 on success.

    D <= 2 (the paper's window): :func:`_stage_dense`; D > 2: :func:`_stage_sparse`.
    """
    fixed, qN, cm = H[2], H[3], H[5]
    n, D = _sizes(fixed, nt, dt)
    K = qN.shape[0] - n
    W = n * D
    Lxx, Lxu, PB = hws[2], hws[3], hws[5]
    As, Bs, Kf, kf = hws[6], hws[7], hws[8], hws[9]
    Pm, pv, PA, Qux, Quu, L, qu = hws[10], hws[11], hws[12], hws[13], hws[14], hws[15], hws[16]
    qx, Inv, e, col, Qs = hws[20], hws[21], hws[22], hws[23], hws[25]
    nz = hws[26]
    P = ws[0]
    last = (n - 1) * D
    Pm[:, :] = 0.0
    pv[:] = 0.0
    for j in range(D):
        g1, g2 = point_curvature(cm, qN, n, P, n + K - 1, K, j, convex)
        Pm[last + j, last + j] = g2
        pv[last + j] = g1
    p, S, E = H[1], H[4], H[6]
    z, Fi, DZ, DF, hzz, hzF, lam_i = ws[2], ws[3], ws[7], ws[8], hws[0], hws[1], hws[19]
    for i in range(K - 1, -1, -1):
        stage_arrays(p, S, E, f2, P, z, Fi, DZ, DF, hzz, hzF, Lxx, Lxu, As, Bs, lam_i, F, lam, i, convex, n, D)
        if D > 2:
            nonzeros(As, Bs, i, nz, D, W)
            ok = _stage_sparse(Pm, pv, As, Bs, i, nz, PA, Lxx, Lxu, qx, PB, Qux, Quu, qu, Kf, kf, L, Inv, Qs, e, col, F,
                               cm, tau, mu, convex, D, W)
        else:
            ok = _stage_dense(Pm, pv, As, Bs, i, PA, Lxx, Lxu, qx, Qux, Quu, qu, Kf, kf, L, Inv, Qs, e, col, F, cm, tau,
                              mu, convex, D, W)
        if not ok:
            return -1
        if i >= 1:  # the cost of the window's newest point (free for i >= 1)
            for j in range(D):
                g1, g2 = point_curvature(cm, qN, n, P, n + i - 1, K, j, convex)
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
        tangent_into(As, Bs, dx, d, i, K, D, W, last)
    return 0


@jit
def newton_direction_into(H, f2, F, tau, mu, convex, d, g, sized):
    """The step d of :func:`newton_step` (``sized`` False: its generic version) and the reduced gradient g at F
    (unpolished rollout); returns its code."""
    ws, hws, lam = rollout_point(H, F)
    hk.force_grad_into(H, ws, F, lam, g)
    if sized:
        return newton_step(H, f2, ws, hws, F, lam, tau, mu, convex, d)
    return newton_step_sized(H, f2, ws, hws, F, lam, tau, mu, convex, d, (), ())

"""The Jacobian J = grad grad Psi of the horizon, written once for any plant and compiled.

- :func:`jacobian_into`: the paper's forward differences ("by separately increasing the components of x with
  dx = 1e-10"), column by column or in coloured groups (:mod:`fpirhc.method.jacobian`), each group
  evaluating again only the constraints and rows it reaches;
- :func:`jacobian_exact_into` (``optimizer.jacobian=exact``, not the paper's): the same matrix from the
  analytic second derivatives, the KKT matrix of the horizon NLP, one plant and one second plant function
  evaluation per constraint.

``H`` and ``ws`` are those of :mod:`fpirhc.method._horizon_kernels`.
"""
from __future__ import annotations

import numpy as np

from . import _horizon_kernels as hk
from ._compile import call_plant, jit, jit_inline
from ._plant_functions import call_second
from ._hessian_kernels import cost_second

__all__ = ["fd_step", "jacobian_into", "jacobian_exact_into", "estimate_jacobian"]


@jit
def fd_step(x, dx):
    """The forward-difference step at x: ``(x + dx) - x`` as represented, or, where dx is below the resolution
    of x (|x| above about 1e6 for dx = 1e-10), the smallest step that changes x."""
    h = (x + dx) - x
    if h == 0.0:
        h = np.nextafter(x, np.inf) - x
    return h


@jit
def jacobian_into(H, ws, x, g0, dx, colour, pattern, ncol, J, fresh=False):
    """Forward-difference Jacobian of grad Psi at x (grad g0 there) into J; ncol perturbation groups.

    ``fresh``: the caller's last :func:`grad_into` was at x, into g0, with this ws (so ws holds the plant's
    partials at x); the rows and partials at x are then taken from there instead of being computed again
    (the same numbers: the gradient is deterministic).

    Full (ncol = nx, colour the identity) or coloured (variables of one colour perturbed together, entries
    outside ``pattern`` zero). The step of each variable is :func:`fd_step`.

    Column group c is ``(grad Psi(x + h) - g0) / h`` with grad Psi(x + h) as :func:`grad_into` computes it,
    but only what the perturbation reaches is computed again: the plant at the constraints whose state or
    force moved (a point P(pt) is in the state of constraints pt-n+1..pt, and of pt+1 through its previous
    point; F(i) in constraint i's; lambda in none), the rows of the constraints any of whose inputs moved, and
    the q rows of the points those constraints read. Every other row is grad Psi(x)'s, as it would be computed
    again, so J is the same, number for number, as ncol full gradient evaluations. With ``fresh``, one
    variable per group and a finite g0, a row no perturbation reaches is (g0 - g0) / h = 0 exactly and is not
    divided out; the perturbed point and the rows written are put back after each group, not copied whole.
    """
    P, R, GZ, GF = ws[0], ws[1], ws[7], ws[8]
    f, p, fixed, qN, S, cm, E = H
    z, Fi = ws[2], ws[3]
    N, D = P.shape
    K = R.shape[0]
    n = N - K
    DK = D * K
    nx = x.size
    back = hk._has_previous(E, n)
    xp = x.copy()
    gp = np.empty(nx)
    R0, GZ0, GF0 = np.empty_like(R), np.empty_like(GZ), np.empty_like(GF)
    gx = np.empty(nx)
    if fresh:
        gx[:] = g0
    else:  # the rows no perturbation reaches (g0 is normally the same numbers; not assumed)
        hk.grad_into(H, ws, x, gx)
    gp[:] = gx
    R0[:] = R
    GZ0[:] = GZ
    GF0[:] = GF
    identity = ncol == nx  # one variable per group, group c = variable c: no scan for the group's members
    for mm in range(nx):
        identity = identity and colour[mm] == mm
    # where g0 is grad Psi(x) (fresh) and finite, a row the perturbation does not reach is exactly
    # (gx - g0) / h = 0: only the reached rows are filled
    sparse = fresh and identity and np.all(np.isfinite(g0))
    members = np.empty(nx, np.int64)
    reached = np.empty(nx, np.int64)
    replant = np.zeros(K, np.bool_)
    changed = np.zeros(K, np.bool_)
    touched = np.zeros(N, np.bool_)
    J[:, :] = 0.0
    for c in range(ncol):
        replant[:] = False
        changed[:] = False
        nm = 0
        if identity:
            members[0] = c
            nm = 1
        else:
            for mm in range(nx):
                if colour[mm] == c:
                    members[nm] = mm
                    nm += 1
        for t in range(nm):
            mm = members[t]
            xp[mm] = x[mm] + fd_step(x[mm], dx)
            b, i = mm // DK, mm % K
            if b == 2:
                changed[i] = True
            elif b == 1:
                replant[i] = True
                changed[i] = True
            else:
                pt = n + i
                for ii in range(max(0, pt - n), min(K - 1, pt) + 1):
                    changed[ii] = True
                    if ii + n > pt:  # pt is in the state, not only the newest point
                        replant[ii] = True
                if back and pt + 1 < K:
                    changed[pt + 1] = True
                    replant[pt + 1] = True
        touched[:] = False
        for i in range(K):
            if changed[i]:
                for s in range(n + 1):
                    touched[i + s] = True
                if back and i > 0:
                    touched[i - 1] = True
        hk.grad_arrays(f, p, fixed, qN, S, cm, E, P, R, z, Fi, GZ, GF, xp, gp, replant, changed, touched)
        # the rows grad_parts wrote: both rows of each changed constraint, the q rows of the touched free points
        nr = 0
        for i in range(K):
            if changed[i]:
                for j in range(D):
                    reached[nr] = DK + j * K + i
                    reached[nr + 1] = 2 * DK + j * K + i
                    nr += 2
        for pt in range(n, N):
            if touched[pt]:
                for k in range(D):
                    reached[nr] = k * K + pt - n
                    nr += 1
        for i in range(K):
            if replant[i]:
                R[i] = R0[i]
                GZ[i] = GZ0[i]
                GF[i] = GF0[i]
        for t in range(nm):
            mm = members[t]
            h = xp[mm] - x[mm]
            if sparse:
                for u in range(nr):
                    rr = reached[u]
                    if pattern[rr, mm]:
                        J[rr, mm] = (gp[rr] - g0[rr]) / h
            else:
                for rr in range(nx):
                    if pattern[rr, mm]:
                        J[rr, mm] = (gp[rr] - g0[rr]) / h
        for t in range(nm):  # back to x and grad Psi(x) for the next group
            xp[members[t]] = x[members[t]]
        for u in range(nr):
            gp[reached[u]] = gx[reached[u]]


@jit_inline
def jacobian_exact_into(H, f2, ws, x, J):
    """The exact J at x into J (nx, nx), symmetric: the Hessian of Psi in the layout of x.

    Per constraint i, with the state z_m(i) = sum_o T[m, o] P(i+o) (T the stencil S, and b_m at o = -1 for
    backward and central velocities), the response r, its partials and, contracted with w = E_0 lambda(i), its
    second partials ``hzz``, ``hzF`` (the second plant function ``f2``; control-affine: no d2r/dF2):

    - the lambda rows, ``dc_j(i)/dP(i+o)_k = E_0j (S[n, o] delta_jk - sum_m dr_j/dz_mk T[m, o])`` and
      ``dc_j(i)/dF_k(i) = -E_0j dr_j/dF_k``, and their transposes;
    - ``-sum T[m, o] hzz[m, k, m', k'] T[m', o']`` between the points i+o, i+o' and ``-sum_m T[m, o]
      hzF[m, k, l]`` between P(i+o)_k and F_l(i) (zero for this package's plants, whose dr/dF is constant);
    - the costs' second derivatives: C'' (T'' at the last point) on the q diagonal, P'' on the F diagonal.

    Fixed points and the point before the horizon are not variables: their rows and columns do not exist.
    """
    f, p, fixed, qN, S, cm, E = H
    P, z, Fi, r, dz, dF = ws[0], ws[2], ws[3], ws[4], ws[5], ws[6]
    n, D = fixed.shape
    N = qN.shape[0]
    K = N - n
    DK = D * K
    back = hk._has_previous(E, n)
    lo = -1 if back else 0
    hzz, hzF, w = np.empty((n, D, n, D)), np.empty((n, D, D)), np.empty(D)
    T = np.zeros((n + 1, n + 2))  # T[m, o + 1]: weight of P(i+o) in z_m(i) (m < n), in the n-th difference (m = n)
    for m in range(n + 1):
        for o in range(n + 1):
            T[m, o + 1] = S[m, o]
        if m < n:
            T[m, 0] = E[2, m]
    J[:, :] = 0.0
    hk.points_from(fixed, x, P)
    for i in range(K):
        hk.state_from(S, E, back, P, i, z)
        for j in range(D):
            Fi[j] = x[DK + j * K + i]
            w[j] = x[2 * DK + j * K + i] * E[0, j]
        call_plant(f, z, Fi, p, r, dz, dF)
        call_second(f2, z, Fi, p, w, hzz, hzF)
        for j in range(D):
            lj, fj = 2 * DK + j * K + i, DK + j * K + i
            for k in range(D):  # dc_j(i)/dF_k(i)
                v = -E[0, j] * dF[j, k]
                J[lj, DK + k * K + i] = v
                J[DK + k * K + i, lj] = v
            for o in range(lo, n + 1):  # dc_j(i)/dP(i+o)_k
                pt = i + o
                if pt < n:
                    continue
                for k in range(D):
                    v = E[0, j] * T[n, o + 1] if k == j else 0.0
                    for m in range(n):
                        v -= E[0, j] * dz[j, m, k] * T[m, o + 1]
                    qk = k * K + pt - n
                    J[lj, qk] = v
                    J[qk, lj] = v
            J[fj, fj] += cost_second(Fi[j], cm, 2, False)
        for o in range(lo, n):  # the Lagrangian's second derivatives: points in the state, and the force
            pt = i + o
            if pt < n:
                continue
            for k in range(D):
                qk = k * K + pt - n
                for l in range(D):
                    v = 0.0
                    for m in range(n):
                        v -= T[m, o + 1] * hzF[m, k, l]
                    J[qk, DK + l * K + i] += v
                    J[DK + l * K + i, qk] += v
                for o2 in range(lo, n):
                    pt2 = i + o2
                    if pt2 < n:
                        continue
                    for l in range(D):
                        v = 0.0
                        for m in range(n):
                            for m2 in range(n):
                                v -= T[m, o + 1] * hzz[m, k, m2, l] * T[m2, o2 + 1]
                        J[qk, l * K + pt2 - n] += v
    for k in range(D):
        for i in range(K):
            J[k * K + i, k * K + i] += cost_second(qN[n + i, k] - P[n + i, k], cm, 0 if i < K - 1 else 1, False)


@jit
def estimate_jacobian(H, f2, ws, x, g, dx, exact, colour, pattern, ncol, J, fresh):
    """J at x (grad g there) into J, as ``optimizer.jacobian`` says: the analytic J (``exact``) or the paper's
    forward differences (``fresh`` as :func:`jacobian_into`'s); returns the gradient evaluations it counts (1, or
    the ncol perturbation groups)."""
    if exact:
        jacobian_exact_into(H, f2, ws, x, J)
        return 1
    jacobian_into(H, ws, x, g, dx, colour, pattern, ncol, J, fresh)
    return ncol

"""The plant functions of the package's plants and their second derivatives, compiled (cfuncs).

A plant function writes the response ``r = q^(n)`` and its partials for a state z and force F
(:data:`fpirhc.method._compile.PLANT_SIGNATURE`); a second plant function the second derivatives contracted with
a weight vector (:data:`PLANT2_SIGNATURE`), what the exact Hessian and the exact J read. The plant classes of
:mod:`fpirhc.method.plant` hold them with their parameter vectors; this module is the dynamics only.
"""
from __future__ import annotations

import numpy as np

from ._compile import ENABLED, LazyFunction, c_function, ipow, jit_inline, plant_function

__all__ = ["PLANT2_SIGNATURE", "second_plant_function", "call_second", "vdp_chain_function", "third_order_function",
           "vdp_chain_second", "third_order_second", "lagged_chain_function", "lagged_chain_second"]


# ---- plant functions: the dynamics, written once ---------------------------------------------------------
@plant_function
def vdp_chain_function(z, F, p, r, dz, dF):
    """A chain of D van der Pol oscillators (paper eq. 9), order 2; ``p = [m, k, L0, b, a^2, sigma, k12, L12]``
    (the first five of length D).

    ``m_j q_j'' = -k_j y_j - b_j (y_j^2 - a_j^2) q_j' + k12 g_j - k12 g_{j-1} + F_j`` with ``y_j = q_j - L0_j``,
    ``g_j = |d|^sigma sign(d)``, ``d = q_{j+1} - q_j - L12`` (neighbours exert reaction forces on each other).
    """
    D = z.shape[1]
    sigma, k12, L12 = p[5 * D], p[5 * D + 1], p[5 * D + 2]
    for j in range(D):
        y = z[0, j] - p[2 * D + j]
        bj, a2 = p[3 * D + j], p[4 * D + j]
        r[j] = -p[D + j] * y - bj * (y * y - a2) * z[1, j] + F[j]
        for m in range(2):
            for k in range(D):
                dz[j, m, k] = 0.0
        for k in range(D):
            dF[j, k] = 0.0
        dz[j, 0, j] = -p[D + j] - 2.0 * bj * y * z[1, j]
        dz[j, 1, j] = -bj * (y * y - a2)
    if k12 != 0.0:
        for j in range(D - 1):
            d = z[0, j + 1] - z[0, j] - L12
            ad = abs(d)
            adm1 = ipow(ad, sigma - 1.0)
            g = adm1 * ad * np.sign(d)
            kd = k12 * sigma * adm1
            r[j] += k12 * g
            r[j + 1] -= k12 * g
            dz[j, 0, j] -= kd
            dz[j, 0, j + 1] += kd
            dz[j + 1, 0, j] += kd
            dz[j + 1, 0, j + 1] -= kd
    for j in range(D):
        im = 1.0 / p[j]
        r[j] = r[j] * im
        for m in range(2):
            for k in range(D):
                dz[j, m, k] = dz[j, m, k] * im
        dF[j, j] = im


@plant_function
def third_order_function(z, F, p, r, dz, dF):
    """m q''' = -k q - b (q^2 - a^2) q' - c q'' + F (one DoF, order 3); p = [m, k, b, a, c]."""
    m, k, b, a, c = p[0], p[1], p[2], p[3], p[4]
    q, v = z[0, 0], z[1, 0]
    r[0] = (-k * q - b * (q * q - a * a) * v - c * z[2, 0] + F[0]) / m
    dz[0, 0, 0] = (-k - 2.0 * b * q * v) / m
    dz[0, 1, 0] = -b * (q * q - a * a) / m
    dz[0, 2, 0] = -c / m
    dF[0, 0] = 1.0 / m


_vdp_chain = jit_inline(vdp_chain_function.py_func)
"""The chain's dynamics as an inlined function: the first half of the lagged chain (the same operations)."""


@plant_function
def lagged_chain_function(z, F, p, r, dz, dF):
    """The van der Pol chain whose acceleration lags by tau, order 3: ``tau q_j^(3) + q_j'' = a_j(q, q', F)`` with
    a_j the chain's acceleration (:func:`vdp_chain_function`; ``p`` is the chain's with ``tau`` at 5 D + 3).

    ``q^(3) = (a(q, q', F) - q'') / tau``: the chain's partials divided by tau, and ``d q_j^(3) / d q_j'' = -1 / tau``.
    """
    _vdp_chain(z, F, p, r, dz, dF)  # r, dF and the rows m = 0, 1 of dz: the order-2 chain's
    D = z.shape[1]
    it = 1.0 / p[5 * D + 3]
    for j in range(D):
        r[j] = (r[j] - z[2, j]) * it
        for m in range(2):
            for k in range(D):
                dz[j, m, k] = dz[j, m, k] * it
        for k in range(D):
            dz[j, 2, k] = 0.0
            dF[j, k] = dF[j, k] * it
        dz[j, 2, j] = -it


# ---- second plant functions: the second derivatives, contracted ----------------------------------------------
if ENABLED:
    from numba import types as _t

    from ._compile import data_pointer

    _ptr = _t.CPointer(_t.float64)
    PLANT2_SIGNATURE = _t.void(_ptr, _ptr, _ptr, _ptr, _ptr, _ptr, _t.intp, _t.intp, _t.intp)
    """``f2(z (n, D), F (D,), p, w (D,), hzz (n, D, n, D), hzF (n, D, D))``: writes
    ``hzz[m, k, o, l] = sum_j w_j d2r_j / dz_mk dz_ol`` and ``hzF[m, k, l] = sum_j w_j d2r_j / dz_mk dF_l``
    (the plant is control-affine: no d2r/dF2). The exact Hessian of the shooting rule reads it. Compiled, its
    C signature passes the arrays' data with n, D and P, as :data:`fpirhc.method._compile.PLANT_SIGNATURE` does."""

    def _second_template(z, F, p, w, hzz, hzF, n, D, P):  # the body of every compiled second plant function
        __plant__(carray(z, (n, D)), carray(F, (D,)), carray(p, (P,)), carray(w, (D,)),  # noqa: F821
                  carray(hzz, (n, D, n, D)), carray(hzF, (n, D, D)))  # noqa: F821

    def second_plant_function(fn):
        """``fn`` as a second plant function of :data:`PLANT2_SIGNATURE`: a cached numba cfunc, made on first use."""
        return LazyFunction(fn, lambda f: c_function(f, _second_template, PLANT2_SIGNATURE))

    @jit_inline
    def call_second(f2, z, F, p, w, hzz, hzF):
        """``f2(z, F, p, w, hzz, hzF)`` for a compiled second plant function (pointers and sizes)."""
        f2(data_pointer(z), data_pointer(F), data_pointer(p), data_pointer(w), data_pointer(hzz), data_pointer(hzF), z.shape[0], z.shape[1], p.size)
else:  # pragma: no cover - the debugging mode
    PLANT2_SIGNATURE = None

    def second_plant_function(fn):
        return LazyFunction(fn, lambda f: f)

    def call_second(f2, z, F, p, w, hzz, hzF):
        f2(z, F, p, w, hzz, hzF)


@second_plant_function
def vdp_chain_second(z, F, p, w, hzz, hzF):
    """Second derivatives of :func:`vdp_chain_function`, contracted with w.

    Own terms of oscillator j: d2/dq_j2 = -2 b_j q_j' / m_j, d2/dq_j dq_j' = -2 b_j y_j / m_j; coupling
    ``g''(d) = sigma (sigma - 1) |d|^(sigma-2) sign(d)`` on q_j, q_{j+1} (0 at d = 0, where it is singular for
    sigma < 2).
    """
    D = z.shape[1]
    sigma, k12, L12 = p[5 * D], p[5 * D + 1], p[5 * D + 2]
    hzz[:, :, :, :] = 0.0
    hzF[:, :, :] = 0.0
    for j in range(D):
        y = z[0, j] - p[2 * D + j]
        c = w[j] / p[j] * p[3 * D + j]
        hzz[0, j, 0, j] -= 2.0 * c * z[1, j]
        hzz[0, j, 1, j] -= 2.0 * c * y
        hzz[1, j, 0, j] -= 2.0 * c * y
    if k12 != 0.0:
        for j in range(D - 1):
            d = z[0, j + 1] - z[0, j] - L12
            ad = abs(d)
            if ad == 0.0:
                continue
            g2 = sigma * (sigma - 1.0) * ipow(ad, sigma - 2.0) * np.sign(d)
            c = k12 * g2 * (w[j] / p[j] - w[j + 1] / p[j + 1])
            hzz[0, j, 0, j] += c
            hzz[0, j + 1, 0, j + 1] += c
            hzz[0, j, 0, j + 1] -= c
            hzz[0, j + 1, 0, j] -= c


_vdp_second = jit_inline(vdp_chain_second.py_func)


@second_plant_function
def lagged_chain_second(z, F, p, w, hzz, hzF):
    """Second derivatives of :func:`lagged_chain_function`, contracted with w: the chain's divided by tau (q''
    enters linearly; hzz is (3, D, 3, D), the chain's entries in its rows and columns m = 0, 1)."""
    _vdp_second(z, F, p, w, hzz, hzF)
    D = z.shape[1]
    it = 1.0 / p[5 * D + 3]
    for m in range(2):
        for k in range(D):
            for o in range(2):
                for l in range(D):
                    hzz[m, k, o, l] = hzz[m, k, o, l] * it


@second_plant_function
def third_order_second(z, F, p, w, hzz, hzF):
    """Second derivatives of :func:`third_order_function`, contracted with w: d2/dq2 = -2 b q' / m,
    d2/dq dq' = -2 b q / m."""
    m, b = p[0], p[2]
    hzz[:, :, :, :] = 0.0
    hzF[:, :, :] = 0.0
    c = w[0] * b / m
    hzz[0, 0, 0, 0] = -2.0 * c * z[1, 0]
    hzz[0, 0, 1, 0] = -2.0 * c * z[0, 0]
    hzz[1, 0, 0, 0] = -2.0 * c * z[0, 0]


# ---- generic evaluation, written once for every plant ------------------------------------------------------

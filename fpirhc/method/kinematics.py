"""The kinematic block: the desired n-th derivative from the tracking error (paper eqs. 1, 2).

With e = q_track - q and Lambda > 0:

- PD-type (eq. 2), ``(d/dt + Lambda)^n e = 0``:
  ``q^(n)_des = q_track^(n) + sum_{l=1..n} C(n, l) Lambda^l e^(n-l)``
- PID-type (eq. 1), ``(d/dt + Lambda)^(n+1) e_int = 0`` with ``e_int = int_{t0}^t e``:
  ``q^(n)_des = q_track^(n) + sum_{l=1..n+1} C(n+1, l) Lambda^l (d/dt)^(n+1-l) e_int``
  (for n = 2: K_D = 3 Lambda, K_P = 3 Lambda^2, K_I = Lambda^3).

The paper starts with PD and "later" switches to PID; the switch time is a parameter.
"""
from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np

from ._compile import as_c, jit
from .settings import INTEGRAL_FROM

__all__ = ["pd_gains", "pid_gains", "desired_response", "desired_into", "INTEGRAL_FROM"]


@lru_cache(maxsize=32)
def pd_gains(n: int, Lam: float) -> np.ndarray:
    """Gains on ``[e, e', ..., e^(n-1)]`` of the PD-type law: ``gain[m] = C(n, n-m) Lambda^(n-m)``."""
    g = np.array([comb(n, n - m) * Lam ** (n - m) for m in range(n)], float)
    g.flags.writeable = False  # cached: shared
    return g


@lru_cache(maxsize=32)
def pid_gains(n: int, Lam: float) -> np.ndarray:
    """Gains on ``[e_int, e, e', ..., e^(n-1)]`` of the PID-type law: ``gain[m] = C(n+1, n+1-m) Lambda^(n+1-m)``."""
    g = np.array([comb(n + 1, n + 1 - m) * Lam ** (n + 1 - m) for m in range(n + 1)], float)
    g.flags.writeable = False  # cached: shared
    return g


@jit
def desired_into(track, z, pd, pid, use_pid, e_int, out):
    """q^(n)_des (D,) into ``out`` from the tracked ``[q, ..., q^(n)]`` (n+1, D) and the state z (n, D).

    PD-type: ``track[n] + sum_m pd[m] e^(m)``; PID-type: ``track[n] + pid[0] e_int + sum_m pid[m+1] e^(m)``,
    with ``e^(m) = track[m] - z[m]``.
    """
    n, D = z.shape
    for j in range(D):
        acc = 0.0
        for m in range(n):
            e = track[m, j] - z[m, j]
            acc += (pid[m + 1] if use_pid else pd[m]) * e
        out[j] = track[n, j] + (pid[0] * e_int[j] + acc if use_pid else acc)


def desired_response(track_n, errors, Lam: float, pid: bool, e_int=None) -> np.ndarray:
    """q^(n)_des for one time step.

    Parameters
    ----------
    track_n : (D,) the tracked trajectory's n-th derivative.
    errors : (n, D) ``[e, e', ..., e^(n-1)]`` with e = q_track - q.
    Lam : float, Lambda.
    pid : bool, PID-type (eq. 1) if True, else PD-type (eq. 2).
    e_int : (D,) integrated error, needed when ``pid``.
    """
    errors = as_c(errors)
    n, D = errors.shape
    track = np.vstack([errors, np.reshape(track_n, (1, D))])  # z = 0: the errors are track[:n] - 0
    out = np.empty(D)
    desired_into(as_c(track), np.zeros((n, D)), as_c(pd_gains(n, Lam)), as_c(pid_gains(n, Lam)), bool(pid),
                 as_c(np.zeros(D) if e_int is None else e_int), out)
    return out

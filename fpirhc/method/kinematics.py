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

__all__ = ["pd_gains", "pid_gains", "desired_response", "INTEGRAL_FROM"]

INTEGRAL_FROM = ("switch", "start")
"""When the PID integral starts: at the PD->PID switch or at the start of control."""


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
    errors = np.asarray(errors, float)
    n = errors.shape[0]
    if pid:
        g = pid_gains(n, Lam)
        return track_n + g[0] * e_int + g[1:] @ errors
    return track_n + pd_gains(n, Lam) @ errors

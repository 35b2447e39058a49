"""Adaptive tracking: the kinematic block, the adaptive deformation and the approximate model (Fig. 1).

Each control cycle: the kinematic block gives ``r_des = q^(n)_des`` from the error to the tracked
trajectory; the adaptive deformation turns it into ``r_def`` using the response the plant realised in
the previous cycle (Dineva's transformation with the linear scalar function, A = 1, D = 0.3); the
approximate model is solved for the force that would give ``r_def``. Non-adaptive: ``r_def = r_des``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .deformation import Deformation
from .kinematics import INTEGRAL_FROM, desired_response
from .plant import Plant

__all__ = ["TRACK_TARGETS", "TrackingSettings", "AdaptiveTracker"]

TRACK_TARGETS = ("estimated", "optimized", "nominal")
"""What the controller tracks in each horizon: qRealEst (paper Figs. 5, 9), qOpt (Fig. 4), or qN."""


@dataclass(frozen=True)
class TrackingSettings:
    """Settings of the tracking controller."""

    target: str = "estimated"
    """Tracked trajectory: 'estimated' (model under the optimised forces), 'optimized' or 'nominal'."""
    adaptive: bool = True
    """Deform the desired response (True) or apply it as is (False)."""
    A: float = 1.0
    """Deformation gain (paper: 1.0 for tracking)."""
    D: float = 0.3
    """Deformation offset D_ad (paper: 0.3)."""
    sign: float = -1.0
    """Deformation sign: -1 convergent (fpirhc), +1 as printed in the paper."""
    Lambda: float = 6.0
    """Lambda of the kinematic block [1/s] (paper: 6)."""
    t_switch: float = 1.0
    """Time of the PD -> PID switch [s]; 0 = PID from the start. The paper says only 'later'."""
    integral_from: str = "switch"
    """PID integral starts at the 'switch' or at the 'start' of control."""

    def __post_init__(self):
        if self.target not in TRACK_TARGETS:
            raise ValueError(f"tracking.target={self.target!r} unknown; allowed: {', '.join(TRACK_TARGETS)}")
        if self.integral_from not in INTEGRAL_FROM:
            raise ValueError(f"tracking.integral_from={self.integral_from!r} unknown; allowed: {', '.join(INTEGRAL_FROM)}")
        if not self.Lambda > 0:
            raise ValueError(f"tracking.Lambda={self.Lambda!r} must be > 0")
        if self.t_switch < 0:
            raise ValueError(f"tracking.t_switch={self.t_switch!r} must be >= 0")
        if self.sign not in (-1.0, 1.0):
            raise ValueError(f"tracking.sign={self.sign!r}; allowed: -1, 1")


class AdaptiveTracker:
    """The tracking controller with its state (integrated error, last deformed and realised response).

    Call :meth:`control` once per cycle, then :meth:`observe` with the response the plant realised.
    """

    def __init__(self, model: Plant, dt: float, settings: TrackingSettings = TrackingSettings()):
        self.model = model
        self.dt = float(dt)
        self.settings = settings
        self.deformation = Deformation("linear", settings.A, settings.D, sign=settings.sign)
        self.e_int = np.zeros(model.dof)
        self.r_def = None
        self.r_prev = None

    def control(self, t: float, track, z):
        """Force for this cycle.

        Parameters
        ----------
        t : float, time since the start of control.
        track : (n+1, D) tracked trajectory's ``[q, q', ..., q^(n)]`` at this cycle.
        z : (n, D) plant state.

        Returns
        -------
        F, r_des, r_def : arrays (D,)
        """
        s = self.settings
        n = self.model.order
        errors = track[:n] - z
        pid = t >= s.t_switch - 1e-12
        r_des = desired_response(track[n], errors, s.Lambda, pid, self.e_int)
        if pid or s.integral_from == "start":
            self.e_int = self.e_int + self.dt * errors[0]
        if s.adaptive and self.r_prev is not None:
            r_def = self.deformation.step(self.r_def, self.r_prev - r_des)
        else:
            r_def = r_des
        self.r_def = r_def
        return self.model.force(z, r_def), r_des, r_def

    def observe(self, r_realised):
        """Record the response the plant realised under the last force."""
        self.r_prev = np.asarray(r_realised, float)

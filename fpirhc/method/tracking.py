"""Adaptive tracking: the kinematic block, the adaptive deformation and the approximate model (Fig. 1).

Each control cycle: the kinematic block gives ``r_des = q^(n)_des`` from the error to the tracked
trajectory; the adaptive deformation turns it into ``r_def`` using the response the plant realised in
the previous cycle (Dineva's transformation with the linear scalar function, A = 1, D = 0.3); the
approximate model is solved for the force that would give ``r_def``. Non-adaptive: ``r_def = r_des``.
"""
from __future__ import annotations

import numpy as np

from ._compile import Kernel, as_c, call_plant, jit, jit_inline, norm
from .deformation import Deformation, step_scale
from .kinematics import desired_into, pd_gains, pid_gains
from .plant import Plant, euler_into, force_into, force_workspace, out_of_bound
from .settings import INTEGRAL_REFS, TRACK_MODES, TRACK_TARGETS, TrackingSettings

__all__ = ["TRACK_MODES", "TRACK_TARGETS", "INTEGRAL_REFS", "TrackingSettings", "AdaptiveTracker", "control_into", "track_steps"]

@jit_inline
def control_into(mf, mp, tc, pd, pid, t, track, ref, z, state, F, rdes, rdef, ws):
    """One control cycle of the tracker: the force F (D,) for the tracked ``[q, ..., q^(n)]`` (n+1, D) at state z.

    ``ref`` (D,) is the position the PID integral integrates the plant's against (the tracked one or the nominal).

    ``tc = (t_switch, integral from start, adaptive, kind, A, D, x*, sign, eps, dt)``; ``state = (e_int, r_def,
    r_prev, flags)`` is updated in place (``flags[0]`` = 1 once a response was observed). The kinematic block
    gives rdes (PD before t_switch, PID from it); the adaptive deformation moves r_def by the last response
    error ``r_prev - rdes``; the model (mf, mp) is solved for the F that gives r_def.
    """
    t_switch, int_start, adaptive, kind, A, Dd, x_star, sign, eps, dt = tc
    e_int, r_def, r_prev, flags = state
    D = z.shape[1]
    use_pid = t >= t_switch - 1e-12
    desired_into(track, z, pd, pid, use_pid, e_int, rdes)
    if use_pid or int_start:
        for j in range(D):
            e_int[j] = e_int[j] + dt * (ref[j] - z[0, j])
    if adaptive and flags[0] != 0.0:
        h = r_prev - rdes
        c = sign * step_scale(kind, A, Dd, x_star, eps, norm(h))
        for j in range(D):
            r_def[j] = r_def[j] + c * h[j]
    else:
        r_def[:] = rdes
    rdef[:] = r_def
    force_into(mf, mp, z, r_def, F, ws)


@jit
def track_steps(mf, mp, xf, xp, tc, pd, pid, z, diffs, refs, k0, state, bound, Zrec, Rrec, Rdes, Rdef, Frec):
    """The K control steps of one horizon: tracker (model mf, mp), exact plant (xf, xp), explicit Euler.

    z (n, D) is advanced in place; per step the state, realised response, r_des, r_def and F are recorded;
    refs (K, D) are the PID integral's reference positions.
    Returns (steps made, diverged): a step whose |q| or |q'| exceeds ``bound``, or whose force is not finite,
    ends the horizon early.
    """
    K = diffs.shape[0]
    n, D = z.shape
    dt = tc[9]
    ws = force_workspace(n, D)
    F, rd, rdf, r = np.empty(D), np.empty(D), np.empty(D), np.empty(D)
    dz, dF = np.empty((D, n, D)), np.empty((D, D))
    r_prev, flags = state[2], state[3]
    for s in range(K):
        control_into(mf, mp, tc, pd, pid, (k0 + s) * dt, diffs[s], refs[s], z, state, F, rd, rdf, ws)
        call_plant(xf, z, F, xp, r, dz, dF)
        Zrec[s] = z
        Rrec[s] = r
        Rdes[s] = rd
        Rdef[s] = rdf
        Frec[s] = F
        r_prev[:] = r
        flags[0] = 1.0
        euler_into(z, r, dt)
        if out_of_bound(z, F, bound):
            return s + 1, True
    return K, False


_control = Kernel(control_into)
_track = Kernel(track_steps)


class AdaptiveTracker:
    """The tracking controller with its state (integrated error, last deformed and realised response).

    Call :meth:`control` once per cycle, then :meth:`observe` with the response the plant realised; or let
    :meth:`run` make the K steps of a horizon against the exact plant (what the closed loop does).
    """

    def __init__(self, model: Plant, dt: float, settings: TrackingSettings = TrackingSettings()):
        self.model = model
        self.dt = float(dt)
        self.settings = settings
        s, n, D = settings, model.order, model.dof
        self.deformation = d = Deformation("linear", s.A, s.D, sign=s.sign)
        self.constants = (float(s.t_switch), s.integral_from == "start", bool(s.adaptive), int(d.code), float(d.A),
                          float(d.D), float(d.x_star), float(d.sign), float(d.eps), self.dt)
        """The settings as the compiled cycle takes them."""
        self.gains = as_c(pd_gains(n, s.Lambda)), as_c(pid_gains(n, s.Lambda))
        self.state = (np.zeros(D), np.zeros(D), np.zeros(D), np.zeros(1))
        """(e_int, r_def, r_prev, flags): updated in place by the compiled cycle."""
        self._ws = force_workspace(n, D)

    @property
    def e_int(self) -> np.ndarray:
        return self.state[0]

    @property
    def r_def(self) -> np.ndarray:
        return self.state[1]

    @property
    def r_prev(self):
        return self.state[2] if self.state[3][0] else None

    def control(self, t: float, track, z, ref=None):
        """Force for this cycle.

        Parameters
        ----------
        t : float, time since the start of control.
        track : (n+1, D) tracked trajectory's ``[q, q', ..., q^(n)]`` at this cycle.
        z : (n, D) plant state.
        ref : (D,) the PID integral's reference position (default: the tracked one, ``track[0]``).

        Returns
        -------
        F, r_des, r_def : arrays (D,)
        """
        D = self.model.dof
        F, rdes, rdef = np.empty(D), np.empty(D), np.empty(D)
        track = as_c(track)
        ref = track[0] if ref is None else as_c(ref)
        _control(self.model.function, self.model.p, self.constants, *self.gains, float(t), track, as_c(ref), as_c(z),
                 self.state, F, rdes, rdef, self._ws)
        return F, rdes, rdef

    def observe(self, r_realised):
        """Record the response the plant realised under the last force."""
        self.state[2][:] = r_realised
        self.state[3][0] = 1.0

    def run(self, exact: Plant, z, diffs, refs, k0: int, bound: float, Zrec, Rrec, Rdes, Rdef, Frec):
        """The K steps of one horizon from state z (advanced in place) tracking ``diffs`` (K, n+1, D): the
        tracked trajectory's differences; ``refs`` (K, D) the PID integral's reference positions. Returns
        (steps made, diverged)."""
        return _track(self.model.function, self.model.p, exact.function, exact.p, self.constants, *self.gains,
                      z, diffs, refs, int(k0), self.state, float(bound), Zrec, Rrec, Rdes, Rdef, Frec)

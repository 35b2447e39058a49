"""The closed loop as a plain Python loop: numpy horizons and solvers, the tracker step by step."""
import math
from math import comb

import numpy as np

from . import plant as P
from .horizon import Horizon
from .solvers import Deformation, solve_rule, solve_shooting


def gains(n, Lam, pid):
    if pid:
        return np.array([comb(n + 1, n + 1 - m) * Lam ** (n + 1 - m) for m in range(n + 1)], float)
    return np.array([comb(n, n - m) * Lam ** (n - m) for m in range(n)], float)


class Tracker:
    """Kinematic block (PD, then PID from t_switch), adaptive deformation, the model solved for F."""

    def __init__(self, model, dt, s):
        self.model, self.dt, self.s = model, dt, s
        self.de = Deformation("linear", s.A, s.D, s.sign)
        self.e_int = np.zeros(model.dof)
        self.r_def = self.r_prev = None

    def control(self, t, track, z):
        s, n = self.s, self.model.order
        errors = track[:n] - z
        pid = t >= s.t_switch - 1e-12
        if pid:
            g = gains(n, s.Lambda, True)
            r_des = track[n] + g[0] * self.e_int + g[1:] @ errors
        else:
            r_des = track[n] + gains(n, s.Lambda, False) @ errors
        if pid or s.integral_from == "start":
            self.e_int = self.e_int + self.dt * errors[0]
        r_def = self.de.step(self.r_def, self.r_prev - r_des) if (s.adaptive and self.r_prev is not None) else r_des
        self.r_def = r_def
        return P.force(self.model, z, r_def), r_des, r_def


def run(exact, model, costs, opt, trk, N, dt, bound, T, nominal, z0, solver=None):
    """dict of per-step arrays (z, r, r_des, r_def, F, q_track) and 'status' ('ok' or 'diverged').

    ``solver(horizon) -> x`` replaces the oracle's own horizon solvers (to compare the tracking alone).
    """
    n, D = model.order, model.dof
    K = N - n
    n_h = int(round(T / dt)) // K
    qN = nominal[:, 0, :]
    z = np.array(z0, float)
    tracker = Tracker(model, dt, trk)
    rec = {k: [] for k in ("z", "r", "r_des", "r_def", "F", "q_track")}
    for h in range(n_h):
        k0 = h * K
        hp = Horizon(model, z, qN[k0:k0 + N], dt, costs)
        if trk.target == "nominal":
            track = qN[k0:k0 + N]
        else:
            if solver is not None:
                x = solver(hp)
            else:
                x = (solve_shooting(hp, opt) if opt.rule == "shooting" else solve_rule(hp, opt))["x"]
            _, F_opt, _ = hp.split(x)
            track = hp.points(x) if trk.target == "optimized" else hp.estimate(F_opt)
        diffs = hp.differences(track)
        for s in range(K):
            k = k0 + s
            F, r_des, r_def = tracker.control(k * dt, diffs[s], z)
            z_next, r = P.euler_step(exact, z, F, dt)
            tracker.r_prev = r
            for key, v in (("z", z), ("r", r), ("r_des", r_des), ("r_def", r_def), ("F", F), ("q_track", track[s])):
                rec[key].append(np.array(v, float))
            z = z_next
            if not (np.abs(z[:2]).max() <= bound and math.isfinite(F.sum())):
                out = {k: np.array(v) for k, v in rec.items()}
                out["status"] = "diverged"
                return out
    out = {k: np.array(v) for k, v in rec.items()}
    out["status"] = "ok"
    return out

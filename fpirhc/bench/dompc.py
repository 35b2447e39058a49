"""do-mpc side by side with fpirhc (issue 11): the horizon NLP posed in do-mpc, timed and checked.

do-mpc (the optional ``[peer]`` extra, ``pip install 'fpirhc[peer]'``) poses the horizon NLP exactly:

- a *discrete-time* model of one explicit-Euler step of the approximate plant, states ``q, v`` (D each),
  input ``F``: ``q+ = q + dt v``, ``v+ = v + dt f(q, v, F)`` (f from :mod:`fpirhc.method._ipopt`, the same
  CasADi expression IPOPT's reference uses), so its states are fpirhc's points ``P(k) = q_k`` and the
  constraints are fpirhc's ``c = 0``;
- ``n_horizon = K = N - 2``, ``t_step = dt``; the nominal window as time-varying parameters;
- the stage cost at k: ``wc_k C(qN(k+1) - (q_k + dt v_k)) + wt_k T(qN(K+1) - P(K+1)) + P(F_k)`` with
  ``P(k+1) = q_k + dt v_k`` and ``P(K+1) = q + 2 dt v + dt^2 f`` at k = K-1 (``wc_0 = 0``: P(1) is fixed;
  ``wt`` is 1 at the last stage only), no terminal cost, no input-change penalty: exactly fpirhc's
  ``C + T + P``;
- IPOPT (do-mpc's default, MUMPS) with ``tol = 1e-8``, printing off.

Measured here (called from :mod:`fpirhc.bench.peer` in the bench run): per-horizon ``make_step`` time on the
captured fig9 horizons (from do-mpc's default guess: states x0, forces 0) against fpirhc's rules; the optimum
(largest force difference where the costs agree, local minima that differ counted apart); and do-mpc's closed
loop (its optimal forces applied to the exact plant) in wall seconds per simulated second.
"""
from __future__ import annotations

import time
import warnings
from statistics import median

import numpy as np

from ..method import _ipopt
from .common import _time_call

__all__ = ["available", "version", "DompcHorizon", "bench_dompc", "dompc_closed_loop", "timed"]

DOMPC_TOL = 1e-8
"""IPOPT's tol inside do-mpc (as the IPOPT reference)."""
TIGHT_TOL = 1e-11
"""IPOPT's tol inside do-mpc for the optimum check (fpirhc's side: shooting to |grad Psi| <= 1e-10)."""
SAME_MINIMUM_RTOL = 1e-8
"""Two solutions are the same local minimum when their fpirhc costs agree to this (relative)."""


def _import():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # do-mpc warns about its optional features (ONNX, opcua, torch)
        try:
            import do_mpc
        except ImportError:
            return None
    return do_mpc


def available() -> bool:
    return _ipopt.available() and _import() is not None


def version() -> str | None:
    m = _import()
    return None if m is None else getattr(m, "__version__", "unknown")


class DompcHorizon:
    """The horizon NLP of fpirhc in do-mpc for a model, costs, N and dt (see the module docstring)."""

    def __init__(self, model, costs, N: int, dt: float, tol: float = DOMPC_TOL):
        do_mpc = _import()
        if do_mpc is None or not _ipopt.available():
            raise ImportError("do-mpc is not installed: pip install 'fpirhc[peer]'")
        if getattr(model, "order", None) != 2 or not hasattr(model, "params"):
            raise NotImplementedError("DompcHorizon supports the order-2 van der Pol chain only")
        ca = _ipopt.ca
        t0 = time.perf_counter()
        self.N, self.dt, self.D, self.K = int(N), float(dt), model.dof, int(N) - 2
        D, K, dt = self.D, self.K, self.dt
        m = do_mpc.model.Model("discrete", "SX")
        q = m.set_variable("_x", "q", shape=(D, 1))
        v = m.set_variable("_x", "v", shape=(D, 1))
        F = m.set_variable("_u", "F", shape=(D, 1))
        qc = m.set_variable("_tvp", "qc", shape=(D, 1))
        qt = m.set_variable("_tvp", "qt", shape=(D, 1))
        wc = m.set_variable("_tvp", "wc")
        wt = m.set_variable("_tvp", "wt")
        r = _ipopt._vdp_response(model.params, [q[j] for j in range(D)], [v[j] for j in range(D)],
                                 [F[j] for j in range(D)])
        m.set_rhs("q", q + dt * v)
        m.set_rhs("v", ca.vertcat(*[v[j] + dt * r[j] for j in range(D)]))
        m.setup()
        # the objective from the set-up model's own symbols (do-mpc's functions take those as inputs)
        q, v, F = m.x["q"], m.x["v"], m.u["F"]
        qc, qt, wc, wt = m.tvp["qc"], m.tvp["qt"], m.tvp["wc"], m.tvp["wt"]
        r = _ipopt._vdp_response(model.params, [q[j] for j in range(D)], [v[j] for j in range(D)],
                                 [F[j] for j in range(D)])
        lterm = 0
        for j in range(D):
            p_next = q[j] + dt * v[j]
            p_last = q[j] + 2.0 * dt * v[j] + dt * dt * r[j]
            lterm = (lterm + wc * _ipopt._cost_expr(costs.C, qc[j] - p_next)
                     + wt * _ipopt._cost_expr(costs.T, qt[j] - p_last) + _ipopt._cost_expr(costs.P, F[j]))
        mpc = do_mpc.controller.MPC(m)
        mpc.settings.n_horizon = K
        mpc.settings.t_step = dt
        mpc.settings.n_robust = 0
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.tol": tol, "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        mpc.set_objective(mterm=0 * q[0], lterm=lterm)
        mpc.set_rterm(F=np.zeros((D, 1)))
        self._nominal = np.zeros((self.N, D))
        tvp = mpc.get_tvp_template()

        def tvp_fun(t_now):
            nom = self._nominal
            for k in range(K + 1):
                tvp["_tvp", k, "qc"] = nom[min(k + 1, self.N - 1)]
                tvp["_tvp", k, "qt"] = nom[self.N - 1]
                tvp["_tvp", k, "wc"] = 0.0 if (k == 0 or k >= K) else 1.0
                tvp["_tvp", k, "wt"] = 1.0 if k == K - 1 else 0.0
            return tvp

        mpc.set_tvp_fun(tvp_fun)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.setup()
        self.mpc = mpc
        self.build_time = time.perf_counter() - t0

    def step(self, z0, nominal, cold: bool = True) -> float:
        """One ``make_step`` for the state z0 (2, D) and nominal window (N, D); ``cold``: from do-mpc's default
        guess (states z0, forces 0), else from its previous solution (what its closed loop does). Returns the
        wall time of ``make_step``."""
        self._nominal = np.asarray(nominal, float)
        x0 = np.asarray(z0, float).reshape(-1, 1)
        if cold:
            self.mpc.x0 = x0
            self.mpc.u0 = np.zeros((self.D, 1))
            self.mpc.set_initial_guess()
        t0 = time.perf_counter()
        self.mpc.make_step(x0)
        return time.perf_counter() - t0

    def forces(self) -> np.ndarray:
        """The optimal forces of the last step, (D, K) in fpirhc's layout."""
        u = self.mpc.opt_x_num
        return np.array([np.asarray(u["_u", k, 0]).ravel() for k in range(self.K)]).T

    def stats(self) -> dict:
        st = self.mpc.solver_stats
        return dict(status=str(st.get("return_status", "")), success=bool(st.get("success", False)),
                    iterations=int(st.get("iter_count", -1)))


def timed(fn, repeats, min_time=0.05, max_number=200):
    """The bench's per-call timer (:func:`fpirhc.bench.common._time_call`) with the peer section's loop limits."""
    return _time_call(fn, repeats, min_time=min_time, max_number=max_number)


def bench_dompc(N, problems, fp, repeats, solve):
    """do-mpc on the captured problems of one N against fpirhc (``solve(problem, rule, tol)`` from the harness;
    ``fp`` the harness's per-horizon record, whose rule times are the comparison).

    Timed: do-mpc at tol 1e-8 from its default guess, against shooting at matched |grad Psi|. The optimum: a
    second do-mpc at tol 1e-11 against shooting to 1e-10; the same minimum when the fpirhc costs of both agree
    to 1e-8 (relative), then the largest force difference; otherwise the cost gap is listed apart."""
    hp0 = problems[0]
    dm = DompcHorizon(hp0.plant, hp0.costs, N, hp0.dt)
    tight = DompcHorizon(hp0.plant, hp0.costs, N, hp0.dt, tol=TIGHT_TOL)
    rows = []
    for hp in problems:
        dm.step(hp.z0, hp.nominal)
        st = dm.stats()
        F = dm.forces()
        x = hp.feasible_point(F)
        grad = float(np.linalg.norm(hp.grad(x)))
        t = timed(lambda: dm.step(hp.z0, hp.nominal), repeats)
        own = solve(hp, "shooting", 1e-10)  # the optimum check: both sides converged tightly
        _, F_own, _ = hp.split(own.x)
        tight.step(hp.z0, hp.nominal)
        F_t = tight.forces()
        x_t = hp.feasible_point(F_t)
        cost_d, cost_f = float(hp.cost(x_t)), float(own.cost)
        same = abs(cost_d - cost_f) <= SAME_MINIMUM_RTOL * max(abs(cost_d), abs(cost_f))
        matched = solve(hp, "shooting", grad)
        t_m = timed(lambda: solve(hp, "shooting", grad), repeats)
        rows.append(dict(time=t, grad=grad, status=st["status"], success=st["success"], iterations=st["iterations"],
                         cost=cost_d, fpirhc_cost=cost_f, same_minimum=bool(same),
                         tight_grad=float(np.linalg.norm(hp.grad(x_t))), tight_status=tight.stats()["status"],
                         force_difference=float(np.abs(F_t - F_own).max()),
                         force_difference_at_tol=float(np.abs(F - F_own).max()),
                         fpirhc_matched_time=t_m, fpirhc_matched_grad=matched.grad_after,
                         matched=bool(matched.grad_after <= grad), ratio=t / t_m))
    same = [r for r in rows if r["same_minimum"]]
    rule_times = {rule: r["time"] for rule, r in fp["rules"].items()}
    t_d = median(r["time"] for r in rows)
    t_m = median(r["fpirhc_matched_time"] for r in rows)
    return dict(N=N, build_time=dm.build_time, time=t_d, grad=median(r["grad"] for r in rows),
                statuses=[r["status"] for r in rows], iterations=median(r["iterations"] for r in rows),
                same_minimum=len(same), distinct_minima=len(rows) - len(same),
                max_force_difference=max((r["force_difference"] for r in same), default=None),
                max_force_difference_at_tol=max((r["force_difference_at_tol"] for r in same), default=None),
                distinct_cost_gaps=[r["cost"] - r["fpirhc_cost"] for r in rows if not r["same_minimum"]],
                fpirhc_matched_time=t_m, matched=all(r["matched"] for r in rows), ratio=t_d / t_m,
                rule_ratios={rule: (t_d / t if t else None) for rule, t in rule_times.items()}, problems=rows)


def dompc_closed_loop(T, N, dt=1e-3):
    """do-mpc's closed loop on fig9's plant: every K steps one warm ``make_step`` from the plant's state, its K
    optimal forces applied to the exact plant (explicit Euler). Returns wall seconds per simulated second."""
    from ..method.plant import euler_step, free_motion
    from ..runs.scenarios import scenario_config
    from ..runs.simulate import build

    cfg = scenario_config("fig9", horizon=N, T=T)
    comp = build(cfg)
    _, Znom, _ = free_motion(comp.exact, T + (N + 1) * dt, dt)
    dm = DompcHorizon(comp.model, comp.costs, N, dt)
    K = N - 2
    z = Znom[0].copy()  # fig9's start: the nominal's first state plus the preset's offsets (as simulate_config)
    z[0] += np.asarray(cfg.q0_offset[:comp.model.dof], float)
    z[1] += np.asarray(cfg.qd0_offset[:comp.model.dof], float)
    steps = int(round(T / dt)) // K
    err = 0.0
    t0 = time.perf_counter()
    for h in range(steps):
        k0 = h * K
        dm.step(z, Znom[k0:k0 + N, 0], cold=(h == 0))
        F = dm.forces()
        for s in range(K):
            z, _ = euler_step(comp.exact, z, F[:, s], dt)
            err = max(err, float(np.abs(z[0] - Znom[k0 + s + 1, 0]).max()))
    wall = time.perf_counter() - t0
    return dict(T=T, N=N, horizons=steps, wall=wall, wall_per_simulated_second=wall / T, max_tracking_error=err)

"""do-mpc side by side with fpirhc (issue 11), and the measurements the issue's targets need.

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

Measured here, all in the bench run: per-horizon ``make_step`` time on the captured fig9 horizons (from
do-mpc's default guess: states x0, forces 0) against fpirhc's rules; the optimum (largest force difference
where the costs agree, local minima that differ counted apart); and closed loops in wall seconds per
simulated second: do-mpc applying its optimal forces to the exact plant, fpirhc adaptive at the paper's
settings and with ``optimizer.rule=shooting``.
"""
from __future__ import annotations

import math
import time
import warnings
from statistics import median

import numpy as np

from ..method import _ipopt

__all__ = ["available", "version", "DompcHorizon", "bench_dompc", "bench_closed_loops", "shooting_growth"]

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


def _time(fn, repeats, min_time=0.05, max_number=200):
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    number = max(1, min(max_number, int(math.ceil(min_time / max(first, 1e-9)))))
    out = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t0) / number)
    return median(out)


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
        t = _time(lambda: dm.step(hp.z0, hp.nominal), repeats)
        own = solve(hp, "shooting", 1e-10)  # the optimum check: both sides converged tightly
        _, F_own, _ = hp.split(own.x)
        tight.step(hp.z0, hp.nominal)
        F_t = tight.forces()
        x_t = hp.feasible_point(F_t)
        cost_d, cost_f = float(hp.cost(x_t)), float(own.cost)
        same = abs(cost_d - cost_f) <= SAME_MINIMUM_RTOL * max(abs(cost_d), abs(cost_f))
        matched = solve(hp, "shooting", grad)
        t_m = _time(lambda: solve(hp, "shooting", grad), repeats)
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


def _dompc_closed_loop(T, N, dt=1e-3):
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
    z = Znom[0].copy()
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


def _fpirhc_closed_loop(T, repeats, **overrides):
    from ..runs.scenarios import scenario_config
    from ..runs.simulate import simulate_config

    cfg = scenario_config("fig9", T=T, **overrides)
    walls = []
    for _ in range(max(1, repeats)):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            res = simulate_config(cfg)
            walls.append(time.perf_counter() - t0)
    wall = median(walls)
    st = res.steps
    err = float(np.nanmax(np.abs(st[[c for c in st if c.startswith("q") and c[1:].isdigit()]].to_numpy()
                                 - st[[c for c in st if c.startswith("qN")]].to_numpy())))
    return dict(T=T, rule=cfg.optimizer.rule, iterations=cfg.optimizer.iterations, horizon=cfg.horizon,
                status=res.status.value, wall=wall, walls=walls, real_time_factor=T / wall,
                wall_per_simulated_second=wall / T, max_tracking_error=err)


def bench_closed_loops(T, repeats, dompc_T, with_dompc=True):
    """fig9 at the paper's settings and with rule=shooting (``T`` simulated s), and do-mpc's loop (``dompc_T``)."""
    out = dict(paper=_fpirhc_closed_loop(T, repeats),
               shooting=_fpirhc_closed_loop(T, repeats, **{"optimizer.rule": "shooting"}))
    if with_dompc:
        out["dompc"] = _dompc_closed_loop(dompc_T, 6)
        out["shooting_short"] = _fpirhc_closed_loop(dompc_T, repeats, **{"optimizer.rule": "shooting"})
    return out


def shooting_growth(horizon: dict, lo: int, hi: int) -> float | None:
    """Exponent p of ``t ~ N^p`` of one converged shooting solve from N = lo to hi (the harness's table)."""
    try:
        a, b = horizon[str(lo)]["rules"]["shooting"]["time"], horizon[str(hi)]["rules"]["shooting"]["time"]
    except KeyError:
        return None
    if not (a and b) or lo == hi:
        return None
    return math.log(b / a) / math.log(hi / lo)


# ---------------------------------------------------------------------------------------------------------
# the issue-11 section of the bench run (the harness calls run() and renders tables())
# ---------------------------------------------------------------------------------------------------------
TARGETS = {
    "ipopt_ratio_10x": "per-horizon solve >= 10x faster than IPOPT at matched |grad Psi|, N = 6 and N = 40",
    "ipopt_ratio_N100": "per-horizon solve >= 5x faster than IPOPT at N = 100",
    "dompc_ratio": "per-horizon solve >= 10x faster than do-mpc's make_step at every N",
    "shooting_growth_exponent": "one converged shooting solve grows as N^p with p <= 1.2 from N = 6 to 100",
    "real_time_factor_40x": "fig9 at the paper's settings >= 40x real time",
    "real_time_factor_shooting": "fig9 with optimizer.rule=shooting >= 20x real time",
}
QUICK = dict(long_horizons=(), closed_loop_T=0.1, dompc_closed_loop_T=0.05)
FULL = dict(long_horizons=(100,), closed_loop_T=6.0, dompc_closed_loop_T=1.0)


def _long_horizon(N, problems, repeats, solve, solve_timed, ipopt_cache, have_ipopt):
    """N beyond the harness's table (100): shooting per horizon (as the harness times it) and IPOPT at matched
    |grad Psi| (the FPI rules' step ladders are left out: at N = 100 they take minutes and never match)."""
    times, grads, statuses = [], [], []
    for hp in problems:
        t, sol, err = solve_timed(hp, "shooting", 0, repeats)
        times.append(t)
        grads.append(sol.grad_after if sol is not None else None)
        statuses.append(sol.status.value if sol is not None else "error")
    out = dict(N=N, nx=problems[0].nx, shooting=dict(time=median(t for t in times if t), grads_after=grads,
                                                      times=times, statuses=statuses))
    if have_ipopt:
        s = ipopt_cache.get(N)
        rows = []
        for hp in problems:
            sol = s.solve(hp)
            g = s.grad_at_solution(hp, sol)["grad"]
            t = _time(lambda: s.solve(hp), repeats)
            m = solve(hp, "shooting", g)
            tm = _time(lambda: solve(hp, "shooting", g), repeats)
            rows.append(dict(time=t, grad=g, status=sol["status"], iterations=sol["iterations"],
                             fpirhc_time=tm, fpirhc_grad=m.grad_after, matched=bool(m.grad_after <= g)))
        t_i, t_f = median(r["time"] for r in rows), median(r["fpirhc_time"] for r in rows)
        out["ipopt"] = dict(time=t_i, fpirhc_matched_time=t_f, ratio=t_i / t_f, matched=all(r["matched"] for r in rows),
                            statuses=[r["status"] for r in rows], problems=rows)
    return out


def run(out, captured, quick, repeats, solve, solve_timed, capture, ipopt_cache, have_ipopt, log, dompc=True):
    """The issue-11 measurements into ``out`` (the harness's result): long horizons, do-mpc per N, closed loops
    and the target keys ``ipopt_ratio`` (N = 100 added), ``dompc_ratio``, ``shooting_growth_exponent``,
    ``real_time_factor_shooting``."""
    p = QUICK if quick else FULL
    have_dompc = dompc and have_ipopt and available()
    sec = dict(dompc_version=version(), skipped=not have_dompc,
               reason=None if have_dompc else ("disabled" if not dompc else "do-mpc not installed (pip install "
                                                                               "'fpirhc[peer]')"), long={}, dompc={})
    for N in p["long_horizons"]:
        log(f"N={N}: capturing problems, shooting and IPOPT at matched |grad Psi|")
        probs, _ = capture(N, 3, 0.3)
        captured[N] = probs
        sec["long"][str(N)] = _long_horizon(N, probs, repeats, solve, solve_timed, ipopt_cache(probs[0]), have_ipopt)
        if have_ipopt:
            out["ipopt_ratio"][str(N)] = sec["long"][str(N)]["ipopt"]["ratio"]
    Ns = sorted(captured)
    out["dompc_ratio"] = {str(N): None for N in Ns}
    if have_dompc:
        for N in Ns:
            log(f"N={N}: do-mpc make_step on the captured problems")
            fp = out["horizon"].get(str(N)) or dict(rules=dict(shooting=sec["long"][str(N)]["shooting"]))
            sec["dompc"][str(N)] = bench_dompc(N, captured[N], fp, repeats, solve)
            out["dompc_ratio"][str(N)] = sec["dompc"][str(N)]["ratio"]
    log("closed loops: fig9 paper settings and rule=shooting" + (", do-mpc" if have_dompc else ""))
    sec["closed_loop"] = bench_closed_loops(p["closed_loop_T"], repeats if not quick else 1, p["dompc_closed_loop_T"],
                                            with_dompc=have_dompc)
    out["real_time_factor_shooting"] = sec["closed_loop"]["shooting"]["real_time_factor"]
    out["real_time_factor_paper_direct"] = sec["closed_loop"]["paper"]["real_time_factor"]
    times = {N: (out["horizon"][str(N)]["rules"]["shooting"]["time"] if str(N) in out["horizon"]
                 else sec["long"][str(N)]["shooting"]["time"]) for N in Ns}
    lo, hi = min(Ns), max(Ns)
    out["shooting_growth_exponent"] = (math.log(times[hi] / times[lo]) / math.log(hi / lo)
                                       if lo != hi and times[lo] and times[hi] else None)
    out["peer"] = sec
    out["targets"].update(TARGETS)
    return out


def verdicts(out) -> dict:
    r = out.get("ipopt_ratio", {})
    v = {}
    v["ipopt_ratio_10x"] = (None if r.get("6") is None or r.get("40") is None
                            else bool(r["6"] >= 10.0 and r["40"] >= 10.0))
    v["ipopt_ratio_N100"] = None if r.get("100") is None else bool(r["100"] >= 5.0)
    d = [x for x in (out.get("dompc_ratio") or {}).values()]
    v["dompc_ratio"] = None if not d or any(x is None for x in d) else bool(all(x >= 10.0 for x in d))
    g = out.get("shooting_growth_exponent")
    v["shooting_growth_exponent"] = None if g is None else bool(g <= 1.2)
    rtf = out.get("real_time_factor")
    v["real_time_factor_40x"] = None if rtf is None else bool(rtf >= 40.0)
    s = out.get("real_time_factor_shooting")
    v["real_time_factor_shooting"] = None if s is None else bool(s >= 20.0)
    return v


def _f(v, scale=1.0, unit="", fmt="{:.3g}"):
    return "-" if v is None else fmt.format(v * scale) + unit


def tables(out) -> list:
    """(title, header, rows) of the issue-11 section, for the harness's renderers."""
    sec = out.get("peer")
    if not sec:
        return []
    tabs = []
    if sec["long"]:
        rows = []
        for N, e in sec["long"].items():
            ip = e.get("ipopt") or {}
            rows.append([N, e["nx"], _f(e["shooting"]["time"], 1e3, " ms"), _f(ip.get("time"), 1e3, " ms"),
                         _f(ip.get("fpirhc_matched_time"), 1e3, " ms"), "yes" if ip.get("matched") else "no",
                         _f(ip.get("ratio"))])
        tabs.append(("long horizons (shooting; IPOPT at matched |grad Psi|)",
                     ["N", "nx", "shooting to 1e-08", "IPOPT solve", "shooting matched", "matched", "ipopt_ratio"], rows))
    if sec["skipped"]:
        tabs.append(("do-mpc", ["status"], [[f"skipped: {sec['reason']}"]]))
    else:
        rules = ("transpose", "newton", "lm", "shooting")
        rows = []
        for N, e in sec["dompc"].items():
            rows.append([N, _f(e["build_time"], 1e3, " ms"), _f(e["time"], 1e3, " ms"), _f(e["iterations"]),
                         _f(e["grad"]), f"{e['same_minimum']} / {e['distinct_minima']}",
                         _f(e["max_force_difference"]) + f" ({_f(e['max_force_difference_at_tol'])} at tol)", ", ".join(_f(g) for g in e["distinct_cost_gaps"]) or "-",
                         _f(e["fpirhc_matched_time"], 1e3, " ms"), _f(e["ratio"])]
                        + [_f(e["rule_ratios"].get(r)) for r in rules])
        tabs.append((f"do-mpc {sec['dompc_version']} make_step on the same problems (medians; from its default guess)",
                     ["N", "build", "make_step", "IPOPT iters", "|grad| at do-mpc", "same / other minimum",
                      "max |F diff| [N] (same; at 1e-8 in brackets)", "cost gap (other)", "shooting matched", "dompc_ratio"]
                     + [f"vs {r}" for r in rules], rows))
    cl = sec["closed_loop"]
    rows = [[f"fpirhc {cl[k]['rule']} x {cl[k]['iterations']} (adaptive)", _f(cl[k]["T"], unit=" s"),
             _f(cl[k]["wall_per_simulated_second"]), _f(cl[k]["real_time_factor"]), _f(cl[k]["max_tracking_error"])]
            for k in ("paper", "shooting", "shooting_short") if k in cl]
    if "dompc" in cl:
        d = cl["dompc"]
        rows.append(["do-mpc (its forces applied)", _f(d["T"], unit=" s"), _f(d["wall_per_simulated_second"]),
                     _f(1.0 / d["wall_per_simulated_second"]), _f(d["max_tracking_error"])])
    tabs.append(("closed loops, fig9 (N = 6): wall seconds per simulated second",
                 ["loop", "T", "wall s / simulated s", "real-time factor", "max |q - qN| [m]"], rows))
    v = verdicts(out)
    keys = dict(ipopt_ratio=_f_dict(out.get("ipopt_ratio")), dompc_ratio=_f_dict(out.get("dompc_ratio")),
                shooting_growth_exponent=_f(out.get("shooting_growth_exponent"), fmt="{:.2f}"),
                real_time_factor=_f(out.get("real_time_factor")),
                real_time_factor_shooting=_f(out.get("real_time_factor_shooting")))
    tabs.append(("targets (issue 11)", ["target", "met"],
                 [[TARGETS[k], {True: "yes", False: "NO", None: "n/a"}[v[k]]] for k in TARGETS]))
    tabs.append(("issue-11 keys", list(keys), [list(keys.values())]))
    return tabs


def _f_dict(d):
    return "-" if not d else ", ".join(f"{k}: {_f(v)}" for k, v in d.items())

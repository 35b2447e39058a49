"""The issue-26 section of the bench: FATROP (:mod:`fpirhc.bench.fatrop`) and acados (:mod:`fpirhc.bench.acados_peer`)
on the captured horizons beside IPOPT and do-mpc, their closed loops, and the Python call path
(:mod:`fpirhc.bench.callpath`).

Per N and horizon, as for do-mpc: the peer solves from fpirhc's start point (q = nominal, F = 0) at tol 1e-8;
fpirhc's |grad Psi| at the peer's forces (the polished feasible point, lambda from the adjoint) is the level the
shooting solver is timed to, through the thin call path :class:`~fpirhc.method.optimizer.HorizonSolver`
(``<peer>_ratio`` = peer time / shooting time at that level; the general path, a solve_horizon call as the IPOPT
and do-mpc rows time it, is recorded beside it). The peer's time is its solver call from Python: FATROP's CasADi
function call; acados' ``solve()`` (its ``set`` calls for the state, parameters and start point untimed); a second solve at a
tight tol against shooting to 1e-10 decides the same minimum (fpirhc costs equal to 1e-8 relative; then the
largest force difference) or another one (its cost gap). Build (code generation, compilation) is timed apart.
acados: converged SQP with the exact Hessian for each regularisation and globalization asked for; the ratio is
the fastest setting that converged on every horizon of that N; SQP_RTI's time per iteration beside fpirhc's one
Newton step (:meth:`HorizonSolver.step`).

Keys: ``fatrop_ratio``, ``acados_ratio`` (per N), ``horizon_call_overhead_us`` (N = 6), ``ocp_peers``.
"""
from __future__ import annotations

from statistics import median

import numpy as np

from ..method.optimizer import HorizonSolver, OptimizerSettings
from . import acados_peer, callpath, fatrop
from .common import SHOOTING_MAX_ITER, _time_call
from .dompc import SAME_MINIMUM_RTOL
from .peer_closed_loop import fig9_loop_setup, peer_closed_loop

__all__ = ["PEERS", "TARGETS", "run", "verdicts", "tables"]

PEERS = ("fatrop", "acados")
TIGHT_TOL = 1e-11
"""The peers' tol for the optimum check (fpirhc's side: shooting to |grad Psi| <= 1e-10)."""
REGULARIZE = ("MIRROR", "PROJECT", "NO_REGULARIZE")
GLOBALIZATION = ("FIXED_STEP", "MERIT_BACKTRACKING")
QUICK = dict(closed_loop_T=0.05, regularize=("MIRROR",))
FULL = dict(closed_loop_T=1.0, regularize=REGULARIZE)
TARGETS = {
    "acados_ratio": "per-horizon solve >= 5x faster than acados' converged SQP at matched |grad Psi|, every N",
    "fatrop_ratio": "per-horizon solve >= 5x faster than FATROP at matched |grad Psi|, every N",
    **callpath.TARGETS,
}


def _timed(fn, repeats):
    return _time_call(fn, repeats, min_time=0.05, max_number=200)


def _compare(hp, F, F_tight, peer_time, solve, repeats):
    """fpirhc's side of one peer solve: |grad Psi| at the peer's forces, shooting timed to it, the same minimum."""
    x = hp.feasible_point(np.asarray(F, float))
    grad = float(np.linalg.norm(hp.grad(x)))
    own = solve(hp, "shooting", 1e-10)
    _, F_own, _ = hp.split(own.x)
    x_t = hp.feasible_point(np.asarray(F_tight, float))
    cost_p, cost_f = float(hp.cost(x_t)), float(own.cost)
    same = bool(abs(cost_p - cost_f) <= SAME_MINIMUM_RTOL * max(abs(cost_p), abs(cost_f)))
    matched = solve(hp, "shooting", grad)
    t_m = t_g = None
    if np.isfinite(grad) and grad > 0:
        hs = HorizonSolver(hp.plant, hp.costs, hp.N, hp.dt, OptimizerSettings(
            rule="shooting", iterations=SHOOTING_MAX_ITER, tol=grad, record_eigenvalues=False))
        t_m = _timed(lambda: hs.solve(hp.z0, hp.nominal), repeats)  # the thin call path
        t_g = _timed(lambda: solve(hp, "shooting", grad), repeats)  # the general one (as the IPOPT and do-mpc rows)
    return dict(time=peer_time, grad=grad, cost=cost_p, fpirhc_cost=cost_f, same_minimum=same,
                cost_gap=cost_p - cost_f, force_difference=float(np.abs(np.asarray(F_tight) - F_own).max()),
                force_scale=float(np.abs(F_own).max()),
                fpirhc_matched_time=t_m, fpirhc_matched_time_solve_horizon=t_g, fpirhc_matched_grad=matched.grad_after,
                fpirhc_iterations=matched.iterations, matched=bool(matched.grad_after <= grad),
                ratio=(peer_time / t_m) if t_m else None)


def _summary(rows, **extra):
    ok = [r for r in rows if r.get("ratio") is not None]
    same = [r for r in rows if r["same_minimum"]]
    t_p = median(r["time"] for r in ok) if len(ok) == len(rows) and ok else None
    t_f = median(r["fpirhc_matched_time"] for r in ok) if ok else None
    return dict(time=t_p, fpirhc_matched_time=t_f, ratio=(t_p / t_f) if (t_p and t_f) else None,
                fpirhc_matched_time_solve_horizon=median(r["fpirhc_matched_time_solve_horizon"] for r in ok) if ok else None,
                grad=median(r["grad"] for r in rows), matched=all(r["matched"] for r in rows),
                same_minimum=len(same), distinct_minima=len(rows) - len(same),
                max_force_difference=max((r["force_difference"] for r in same), default=None),
                max_relative_force_difference=max((r["force_difference"] / r["force_scale"] for r in same
                                                   if r["force_scale"] > 0), default=None),
                distinct_cost_gaps=[r["cost_gap"] for r in rows if not r["same_minimum"]], problems=rows, **extra)


def bench_fatrop(N, problems, solve, repeats):
    hp0 = problems[0]
    fh = fatrop.FatropHorizon(hp0.plant, hp0.costs, N, hp0.dt)
    tight = fatrop.FatropHorizon(hp0.plant, hp0.costs, N, hp0.dt, tol=TIGHT_TOL)
    rows = []
    for hp in problems:
        sol = fh.solve(hp.z0, hp.nominal)
        t = _timed(lambda: fh.solve(hp.z0, hp.nominal), repeats)
        st = tight.solve(hp.z0, hp.nominal)
        r = _compare(hp, sol["F"], st["F"], t, solve, repeats)
        r.update(status=sol["status"], success=sol["success"], iterations=sol["iterations"],
                 tight_status=st["status"], fatrop_time_total=sol["own_time"])
        rows.append(r)
    return _summary(rows, N=N, build_time=fh.build_time, iterations=median(r["iterations"] for r in rows),
                    statuses=sorted({r["status"] for r in rows}))


def _acados_N(N, problems, res, solve, repeats):
    """fpirhc's side of the worker's output for one N: every setting, and the fastest one that converged."""
    settings = {}
    for reg, rec in res["sqp"].items():
        if "error" in rec:
            settings[reg] = dict(error=rec["error"])
            continue
        for glob, prow in rec["globalization"].items():
            conv = all(p["status"] == 0 for p in prow)
            entry = dict(regularize=reg, globalization=glob, converged=sum(p["status"] == 0 for p in prow),
                         of=len(prow), statuses=[p["status"] for p in prow],
                         iterations=[p["iterations"] for p in prow], build_time=rec["build_time"])
            if conv:
                rows = []
                for hp, p in zip(problems, prow):
                    r = _compare(hp, np.array(p["F"]), np.array(p["F_tight"]), p["time"], solve, repeats)
                    r.update(iterations=p["iterations"], status=p["status"], tight_status=p["tight_status"],
                             time_tot=p.get("time_tot"))
                    rows.append(r)
                entry.update(_summary(rows))
                entry["iterations_median"] = median(p["iterations"] for p in prow)
            settings[f"{reg}/{glob}"] = entry
    done = [e for e in settings.values() if e.get("time") is not None and e.get("ratio") is not None]
    best = min(done, key=lambda e: e["time"]) if done else None
    return dict(N=N, settings=settings, best=(f"{best['regularize']}/{best['globalization']}" if best else None),
                ratio=best["ratio"] if best else None, rti=res.get("rti"))


def _fpirhc_steps(problems, repeats):
    """fpirhc's one Newton step through :meth:`HorizonSolver.step` (tol 0: the step is always made), medians over
    the problems: from the start point (F = 0, the costliest first step) and at the problem's converged solution
    (what a real-time iteration meets once the loop has converged, as acados' SQP_RTI timings do)."""
    from ..method.optimizer import SOLVER_SETTINGS

    hp = problems[0]
    one = HorizonSolver(hp.plant, hp.costs, hp.N, hp.dt, OptimizerSettings(rule="shooting", iterations=1, tol=0.0,
                                                                           record_eigenvalues=False))
    full = HorizonSolver(hp.plant, hp.costs, hp.N, hp.dt, SOLVER_SETTINGS)
    start, at_opt = [], []
    for p in problems:
        x0, x_star = p.initial_guess(), full.solve(p.z0, p.nominal).x.copy()
        start.append(_time_call(lambda: one.step(p.z0, p.nominal, x0), repeats, min_time=0.05))
        at_opt.append(_time_call(lambda: one.step(p.z0, p.nominal, x_star), repeats, min_time=0.05))
    return dict(from_start=median(start), at_solution=median(at_opt))


def _fatrop_loop(T, N):
    def make(comp, N, dt):
        fh = fatrop.FatropHorizon(comp.model, comp.costs, N, dt)
        state = {}

        def solve(z, window, first):
            sol = fh.solve(z, window, None if first else state["w"])
            state["w"] = sol["w"]
            solve.iterations.append(sol["iterations"])
            return sol["F"]
        solve.iterations = []
        return solve
    return peer_closed_loop(make, T, N)


def run(out, captured, quick, repeats, solve, log, peers=PEERS, create_env=False, closed_loop_N=6):
    """The issue-26 measurements into ``out``; ``solve(problem, rule, tol)`` is the harness's fpirhc solve."""
    p = QUICK if quick else FULL
    Ns = sorted(captured)
    sec = dict(peers=list(peers), fatrop=dict(skipped=True), acados=dict(skipped=True), call_path={}, closed_loop={})
    out["fatrop_ratio"] = {str(N): None for N in Ns}
    out["acados_ratio"] = {str(N): None for N in Ns}
    for N in (6,) if 6 in captured else ():
        log("call path: HorizonSolver.solve / .step against the kernel, N=6")
        sec["call_path"][str(N)] = callpath.bench_call_path(captured[N], repeats)
    out["horizon_call_overhead_us"] = sec["call_path"]["6"]["direct_overhead_us"] if "6" in sec["call_path"] else None
    T = p["closed_loop_T"]
    from .solvers import bench_closed_loop

    log(f"closed loop: fpirhc shooting with its forces applied (tracking.mode=direct), warm start shift, T={T}")
    sec["closed_loop"] = dict(fpirhc_direct=bench_closed_loop(T, repeats, **{
        "optimizer.rule": "shooting", "tracking.mode": "direct", "optimizer.warm_start": "shift"}))
    if "fatrop" in peers and fatrop.available():
        from ..method import _ipopt

        f = dict(skipped=False, casadi=_ipopt.casadi_version(), tol=fatrop.FATROP_TOL, tight_tol=TIGHT_TOL,
                 options="structure_detection=auto, exact Hessian, expand=True", per_N={})
        for N in Ns:
            log(f"N={N}: FATROP on the captured problems")
            f["per_N"][str(N)] = bench_fatrop(N, captured[N], solve, repeats)
            out["fatrop_ratio"][str(N)] = f["per_N"][str(N)]["ratio"]
        log(f"closed loop: FATROP as the horizon solver (N={closed_loop_N}, T={T})")
        f["closed_loop"] = _fatrop_loop(T, closed_loop_N)
        sec["fatrop"] = f
    elif "fatrop" in peers:
        sec["fatrop"] = dict(skipped=True, reason="CasADi without the FATROP plugin (pip install 'fpirhc[bench]')")
    else:
        sec["fatrop"] = dict(skipped=True, reason="not in --peers")
    if "acados" in peers and quick and not create_env:
        sec["acados"] = dict(skipped=True, reason="--quick: only when asked for (--peers acados)")
    elif "acados" in peers:
        sec["acados"] = _run_acados(out, captured, Ns, p, repeats, solve, log, create_env, closed_loop_N, T)
    else:
        sec["acados"] = dict(skipped=True, reason="not in --peers")
    if "6" in sec["call_path"]:
        sec["fpirhc_step_time"] = {str(N): _fpirhc_steps(captured[N], repeats) for N in Ns}
    out["ocp_peers"] = sec
    out["targets"].update(TARGETS)
    return out


def _run_acados(out, captured, Ns, p, repeats, solve, log, create_env, closed_loop_N, T):
    try:
        python, site = acados_peer.find_env(create=create_env, log=log)
        hp0 = captured[Ns[0]][0]
        comp, Znom, z = fig9_loop_setup(T, closed_loop_N)
        base = dict(N=closed_loop_N, T=T, tol=1e-8, z0=z.tolist(), nominal=Znom[:, 0].tolist())
        loop = [dict(base, globalization=g, start=s) for g in GLOBALIZATION for s in ("warm", "cold")] + \
            [dict(base, solver_type="SQP_RTI", start="warm")]  # one real-time iteration per horizon
        job = acados_peer.job_spec(captured, hp0.plant, comp.exact, hp0.costs, hp0.dt, repeats, 1e-8, TIGHT_TOL,
                                   p["regularize"], GLOBALIZATION, closed_loop=loop)
        log(f"acados: worker in {python} (N = {', '.join(map(str, Ns))}; regularize {', '.join(p['regularize'])})")
        res = acados_peer.run_worker(job, python, site, log=log)
    except acados_peer.PeerUnavailable as exc:
        log(f"acados skipped: {exc}")
        return dict(skipped=True, reason=str(exc))
    a = dict(skipped=False, python=res.get("python"), casadi=res.get("casadi"), package=_version(python),
             tol=1e-8, tight_tol=TIGHT_TOL, options="SQP, EXACT Hessian, EXTERNAL cost, DISCRETE dynamics, tf = K, "
             "PARTIAL_CONDENSING_HPIPM", per_N={}, closed_loops=res.get("closed_loop") or [])
    # the loop of the setting that converged on most horizons, then the fastest
    sqp = [d for d in a["closed_loops"] if d["solver_type"] == "SQP"]
    a["closed_loop"] = min(sqp, key=lambda d: (d["nonzero_statuses"], d["wall"]), default=None)
    a["closed_loop_rti"] = next((d for d in a["closed_loops"] if d["solver_type"] == "SQP_RTI"), None)
    for N in Ns:
        a["per_N"][str(N)] = _acados_N(N, captured[N], res["horizons"][str(N)], solve, repeats)
        out["acados_ratio"][str(N)] = a["per_N"][str(N)]["ratio"]
    return a


def _version(python) -> str | None:
    import subprocess

    r = subprocess.run([str(python), "-m", "pip", "show", acados_peer.PACKAGE], capture_output=True, text=True)
    for line in r.stdout.splitlines():
        if line.startswith("Version:"):
            return line.split(":", 1)[1].strip()
    return None


def verdicts(out) -> dict:
    v = {}
    for key in ("acados_ratio", "fatrop_ratio"):
        d = list((out.get(key) or {}).values())
        v[key] = None if not d or any(x is None for x in d) else bool(all(x >= 5.0 for x in d))
    v.update(callpath.verdicts(out))
    return v


def _f(v, scale=1.0, unit="", fmt="{:.3g}"):
    return "-" if v is None else fmt.format(v * scale) + unit


def tables(out) -> list:
    sec = out.get("ocp_peers")
    if not sec:
        return []
    tabs = callpath.rows(dict(call_path=sec["call_path"]))
    f = sec["fatrop"]
    if f.get("skipped"):
        tabs.append(("FATROP", ["status"], [[f"skipped: {f.get('reason')}"]]))
    else:
        rows = [[N, _f(e["build_time"], 1e3, " ms"), _f(e["time"], 1e3, " ms"), _f(e["iterations"]), _f(e["grad"]),
                 f"{e['same_minimum']} / {e['distinct_minima']}",
                 _f(e["max_force_difference"]) + f" ({_f(e.get('max_relative_force_difference'))})",
                 ", ".join(_f(g) for g in e["distinct_cost_gaps"]) or "-", _f(e["fpirhc_matched_time"], 1e3, " ms"),
                 "yes" if e["matched"] else "no", _f(e["ratio"])] for N, e in f["per_N"].items()]
        tabs.append((f"FATROP (CasADi {f['casadi']} nlpsol 'fatrop', {f['options']}; from fpirhc's start; medians)",
                     ["N", "build", "FATROP solve", "iters", "|grad| at FATROP", "same / other minimum",
                      "max |F diff| [N] (/ max |F|)", "cost gap (other)", "shooting matched", "matched", "fatrop_ratio"],
                     rows))
    a = sec["acados"]
    if a.get("skipped"):
        tabs.append(("acados", ["status"], [[f"skipped: {a.get('reason')}"]]))
    else:
        rows, scan = [], []
        steps = sec.get("fpirhc_step_time") or {}
        for N, e in a["per_N"].items():
            b = e["settings"].get(e["best"]) if e["best"] else None
            rti = e.get("rti") or {}
            rows.append([N, e["best"] or "none converged", _f(b and b["build_time"], 1, " s"), _f(b and b["time"], 1e3, " ms"),
                         _f(b and b["iterations_median"]), _f(b and b["grad"]),
                         f"{b['same_minimum']} / {b['distinct_minima']}" if b else "-",
                         _f(b and b["max_force_difference"]) + f" ({_f(b and b.get('max_relative_force_difference'))})",
                         (", ".join(_f(g) for g in b["distinct_cost_gaps"]) or "-") if b else "-",
                         _f(b and b["fpirhc_matched_time"], 1e3, " ms"), _f(e["ratio"]),
                         _f(rti.get("time_per_iteration"), 1e6, " us"),
                         _f((steps.get(N) or {}).get("at_solution"), 1e6, " us") + " ("
                         + _f((steps.get(N) or {}).get("from_start"), 1e6, " us") + " from F = 0)"])
            for key, s in e["settings"].items():
                scan.append([N, key, s.get("error") or f"{s['converged']} / {s['of']}",
                             ", ".join(map(str, s.get("iterations", []))), _f(s.get("time"), 1e3, " ms")])
        tabs.append((f"acados ({acados_peer.PACKAGE} {a['package']}, Python {a['python']}; {a['options']}; fastest "
                     "converged setting; medians)",
                     ["N", "setting", "build", "SQP solve", "SQP iters", "|grad| at acados", "same / other minimum",
                      "max |F diff| [N] (/ max |F|)", "cost gap (other)", "shooting matched", "acados_ratio",
                      "SQP_RTI per iteration", "fpirhc one Newton step at the solution"], rows))
        tabs.append(("acados settings scan (converged horizons, SQP iterations per horizon, median solve)",
                     ["N", "regularize / globalization", "converged", "iterations", "solve"], scan))
    cl = []
    d = sec["closed_loop"].get("fpirhc_direct")
    if d:
        cl.append(["fpirhc shooting (F_opt applied: tracking.mode=direct, warm_start=shift)", _f(d["T"], unit=" s"),
                   _f(d["wall_per_simulated_second"]), _f(d["max_tracking_error"]), "-"])
    al = a.get("closed_loop")
    acados_name = f"acados SQP ({al['globalization']}, {al['start']} start; {al['nonzero_statuses']} of {al['horizons']} " \
                  f"horizons unconverged)" if al else ""
    for name, d in (("FATROP", f.get("closed_loop")), (acados_name, al),
                    ("acados SQP_RTI (one iteration per horizon, warm start)", a.get("closed_loop_rti"))):
        if d:
            cl.append([f"{name}, its forces applied" + (", warm-started from its last solution" if name == "FATROP" else ""),
                       _f(d["T"], unit=" s"),
                       _f(d["wall_per_simulated_second"]), _f(d["max_tracking_error"]), _f(d.get("iterations_median"))])
    if cl:
        tabs.append(("closed loops with a peer as the horizon solver (fig9, N = 6)",
                     ["loop", "T", "wall s / simulated s", "max |q - qN| [m]", "iterations per horizon"], cl))
    v = verdicts(out)
    tabs.append(("targets (issue 26)", ["target", "met"],
                 [[TARGETS[k], {True: "yes", False: "NO", None: "n/a"}[v[k]]] for k in TARGETS]))
    keys = dict(acados_ratio=_fd(out.get("acados_ratio")), fatrop_ratio=_fd(out.get("fatrop_ratio")),
                horizon_call_overhead_us=_f(out.get("horizon_call_overhead_us"), fmt="{:.1f}"))
    tabs.append(("issue-26 keys", list(keys), [list(keys.values())]))
    return tabs


def _fd(d):
    return "-" if not d else ", ".join(f"{k}: {_f(v)}" for k, v in d.items())

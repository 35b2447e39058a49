"""The issue-11 section of the bench run: N = 100, do-mpc per N (:mod:`fpirhc.bench.dompc`), the closed loops, the
targets; the harness calls :func:`run` and renders :func:`tables` (and :func:`verdicts`).

Keys it adds to the bench JSON: ``ipopt_ratio["100"]``, ``dompc_ratio`` per N, ``shooting_growth_exponent``
(one converged shooting solve, N = 6 -> 100), ``real_time_factor_shooting`` (fig9 with
``optimizer.rule=shooting``), ``real_time_factor_exact_jacobian`` (fig9 with ``optimizer.jacobian=exact``, not
the paper's settings) and ``peer`` with everything measured.
"""
from __future__ import annotations

import math
from statistics import median

from .dompc import available, bench_dompc, dompc_closed_loop, timed, version

__all__ = ["TARGETS", "run", "verdicts", "tables", "bench_closed_loops"]


def _fpirhc_closed_loop(T, repeats, **overrides):
    from .solvers import bench_closed_loop

    return bench_closed_loop(T, repeats, **overrides)


def bench_closed_loops(T, repeats, dompc_T, with_dompc=True):
    """fig9 at the paper's settings, with the exact J instead of its forward differences (not the paper's
    settings: for comparison) and with rule=shooting (``T`` simulated s), and do-mpc's loop (``dompc_T``)."""
    out = dict(paper=_fpirhc_closed_loop(T, repeats),
               paper_exact_J=_fpirhc_closed_loop(T, repeats, **{"optimizer.jacobian": "exact"}),
               shooting=_fpirhc_closed_loop(T, repeats, **{"optimizer.rule": "shooting"}))
    if with_dompc:
        out["dompc"] = dompc_closed_loop(dompc_T, 6)
        out["shooting_short"] = _fpirhc_closed_loop(dompc_T, repeats, **{"optimizer.rule": "shooting"})
    return out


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
            t = timed(lambda: s.solve(hp), repeats)
            m = solve(hp, "shooting", g)
            tm = timed(lambda: solve(hp, "shooting", g), repeats)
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
    log("closed loops: fig9 paper settings, with the exact J, rule=shooting" + (", do-mpc" if have_dompc else ""))
    sec["closed_loop"] = bench_closed_loops(p["closed_loop_T"], repeats if not quick else 1, p["dompc_closed_loop_T"],
                                            with_dompc=have_dompc)
    out["real_time_factor_shooting"] = sec["closed_loop"]["shooting"]["real_time_factor"]
    out["real_time_factor_paper_direct"] = sec["closed_loop"]["paper"]["real_time_factor"]
    out["real_time_factor_exact_jacobian"] = sec["closed_loop"]["paper_exact_J"]["real_time_factor"]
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
    label = dict(paper_exact_J=", optimizer.jacobian=exact")
    rows = [[f"fpirhc {cl[k]['rule']} x {cl[k]['iterations']} (adaptive{label.get(k, '')})", _f(cl[k]["T"], unit=" s"),
             _f(cl[k]["wall_per_simulated_second"]), _f(cl[k]["real_time_factor"]), _f(cl[k]["max_tracking_error"])]
            for k in ("paper", "paper_exact_J", "shooting", "shooting_short") if k in cl]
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

"""Per-horizon cost against the number of degrees of freedom D and the order (issue 25): ``--only dof``.

For each order (2: ``scenario=chain``, 3: ``scenario=third_order``), D and N (6, 40), a few horizon problems are
captured from a real closed loop of that chain (the plant state at a horizon's start and the nominal window, as
:func:`fpirhc.bench.solvers.capture_problems` does for fig9) and timed:

- one converged shooting solve (exact Hessian, Riccati step, to |grad Psi| <= 1e-8) and the paper's 21-step
  solve (transpose, J every 10): median seconds per solve; the growth exponent p of ``t ~ D^p`` from D = 2 to 16
  (the endpoints) and by least squares over every D >= 2. The Riccati step's arithmetic is O(N D^3); the
  gradient's and the forward-difference J's O(N D) and O(N D^2);
- CasADi/IPOPT on the same NLP for D = 2, 8, 16 (order 2) at N = 6 and 40, and shooting run to IPOPT's own
  |grad Psi| (matched): ``ipopt_ratio_dof[N][D]`` = IPOPT time / shooting time at matched |grad Psi|;
- the converged shooting solve under each stopping rule (``optimizer.stop``: 'tol', the default, and 'stall', which
  also ends a solve whose |grad Psi| stalls at its round-off floor above tol): ``times[..][D]['shooting_stop']``,
  the steps, time and statuses per rule (issue 25c: order 3, N = 40, D >= 8 is where they differ);
- the converged shooting solve under each rule for a refused exact step (inertia or radius; ``optimizer.indefinite``:
  'convex', the default, and 'shift', IPOPT's inertia correction): ``times[..][D]['shooting_indefinite']``, and at
  IPOPT's |grad Psi| ``ipopt[N][D]['shift']`` with its ratio ``ipopt_ratio_dof_shift[N][D]`` (a reading beside
  ``ipopt_ratio_dof``, which stays the default's and is the target's; issue 25d: order 2, N = 40, D = 8 / 16,
  horizon 3 is indefinite on most Newton steps).

Targets: shooting >= 10x IPOPT at every D measured; growth in D no worse than D^2 up to D = 16.
"""
from __future__ import annotations

import math
import time
import warnings

import numpy as np

from ..method import _ipopt
from ..method.horizon import HorizonProblem
from ..method.optimizer import OptimizerSettings, solve_horizon
from ..method.plant import free_motion
from ..method.settings import INDEFINITE_RULES, STOP_RULES
from ..runs.scenarios import scenario_config
from ..runs.simulate import build, simulate_config
from .common import PAPER_ITERATIONS, SHOOTING_MAX_ITER, SHOOTING_TOL, _log, _med, _time_call
from .solvers import _solve

__all__ = ["TARGETS", "QUICK", "FULL", "capture", "bench_dof", "verdicts", "tables"]

TARGETS = {
    "ipopt_ratio_dof": "chains of D = 2, 8, 16 (order 2): shooting at matched |grad Psi| at least 10x faster than IPOPT",
    "dof_growth": "shooting and the paper's 21-step solve: per-horizon time growth in D no worse than D^2 up to D = 16",
}
QUICK = dict(dofs=(1, 2, 4), horizons=(6,), orders=(2, 3), ipopt_dofs=(2,), problems=1, repeats=1, capture_T=0.05)
FULL = dict(dofs=(1, 2, 4, 8, 16), horizons=(6, 40), orders=(2, 3), ipopt_dofs=(2, 8, 16), problems=2, repeats=3,
            capture_T=0.12)
SCENARIO = {2: "chain", 3: "third_order"}


def capture(D: int, N: int, order: int, count: int, T: float):
    """``count`` HorizonProblems of a closed loop of the chain of D (order 2 or 3) at horizon N, spread over T s."""
    cfg = scenario_config(SCENARIO[order], horizon=N, T=T, **{"plant.dof": D, "optimizer.record_eigenvalues": False})
    comp = build(cfg)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate_config(cfg)
    K, dt = N - order, cfg.dt
    _, Znom, _ = free_motion(comp.exact, cfg.T + (N + 1) * dt, dt, z0=comp.start)
    st, n_h = res.steps, len(res.horizons)
    picks = sorted(set(np.linspace(1, max(1, n_h - 1), min(count, max(1, n_h - 1))).round().astype(int).tolist()))
    names = [lambda j: f"q{j}"] + [lambda j, m=m: f"d{m}q{j}" for m in range(1, order)]
    out = []
    for h in picks:
        k0 = h * K
        if k0 >= len(st):
            continue
        z0 = np.array([[st[name(j + 1)].iloc[k0] for j in range(D)] for name in names])
        out.append(HorizonProblem(comp.model, z0, Znom[k0:k0 + N, 0, :], dt, comp.costs))
    return out


def _fit(ds, ts):
    """Least-squares p of log t = p log D + c over the D >= 2 with a time (None if fewer than two)."""
    pts = [(math.log(d), math.log(t)) for d, t in zip(ds, ts) if d >= 2 and t]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def _endpoints(ds, ts, lo=2, hi=16):
    t = dict(zip(ds, ts))
    if not (t.get(lo) and t.get(hi)):
        return None
    return math.log(t[hi] / t[lo]) / math.log(hi / lo)


def _shoot(hp, stop="tol", indefinite="convex", tol=SHOOTING_TOL):
    """The converged shooting solve as :func:`fpirhc.bench.solvers._solve` makes it, with ``optimizer.stop`` and
    ``optimizer.indefinite``."""
    s = OptimizerSettings(rule="shooting", iterations=SHOOTING_MAX_ITER, record_eigenvalues=False, tol=tol,
                          stop=stop, indefinite=indefinite)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return solve_horizon(hp, s)


def _readings(probs, repeats, key, values):
    """{value: time, Newton steps, |grad Psi| after (medians), per problem times, steps and statuses} of the converged
    solve per value of the setting ``key`` ('stop' or 'indefinite', the keyword of :func:`_shoot`)."""
    out = {}
    for v in values:
        sols = [_shoot(hp, **{key: v}) for hp in probs]
        times = [_time_call(lambda hp=hp: _shoot(hp, **{key: v}), repeats, min_time=0.05, max_number=200)
                 for hp in probs]
        out[v] = dict(time=_med(times), times=times,
                      iterations=_med([s.iterations for s in sols]), steps=[s.iterations for s in sols],
                      grad_after=_med([s.grad_after for s in sols]), statuses=[s.status.value for s in sols])
    return out


def _ipopt_matched(problems, repeats, tol=1e-8):
    """IPOPT per problem, then shooting to IPOPT's |grad Psi|: medians and the ratio."""
    hp0 = problems[0]
    solver = _ipopt.IpoptHorizon(hp0.plant, hp0.costs, hp0.N, hp0.dt, tol=tol, warm_start=False)
    rows = []
    for hp in problems:
        sol = solver.solve(hp)
        at = solver.grad_at_solution(hp, sol)
        g = at["grad"]
        t_ip = _time_call(lambda: solver.solve(hp), repeats, min_time=0.05, max_number=50)
        target = max(g, 1e-12) if np.isfinite(g) else tol
        sh = _solve(hp, "shooting", SHOOTING_MAX_ITER, tol=target)
        t_sh = _time_call(lambda: _solve(hp, "shooting", SHOOTING_MAX_ITER, tol=target), repeats, min_time=0.05,
                          max_number=200)
        sf = _shoot(hp, indefinite="shift", tol=target)  # the 'shift' reading, to the same |grad Psi|
        t_sf = _time_call(lambda: _shoot(hp, indefinite="shift", tol=target), repeats, min_time=0.05, max_number=200)
        c_ip = float(hp.cost(at["x"]))
        rows.append(dict(ipopt_time=t_ip, ipopt_grad=g, ipopt_status=sol["status"], ipopt_iterations=sol["iterations"],
                         ipopt_cost=c_ip, shooting_time=t_sh, shooting_grad=sh.grad_after,
                         shooting_iterations=sh.iterations, shooting_cost=float(hp.cost(sh.x)),
                         matched=bool(np.isfinite(sh.grad_after) and sh.grad_after <= target),
                         shift_time=t_sf, shift_grad=sf.grad_after, shift_iterations=sf.iterations,
                         shift_cost=float(hp.cost(sf.x)),
                         shift_matched=bool(np.isfinite(sf.grad_after) and sf.grad_after <= target)))
        for who in ("shooting", "shift"):  # which minimum: the cost at the solution, against IPOPT's
            gap = cost_gap(rows[-1][f"{who}_cost"], c_ip)
            rows[-1][f"{who}_cost_gap"] = gap
            rows[-1][f"{who}_same_minimum"] = bool(gap is not None and abs(gap) <= SAME_MINIMUM)
    ti, ts = _med([r["ipopt_time"] for r in rows]), _med([r["shooting_time"] for r in rows])
    tf = _med([r["shift_time"] for r in rows])
    return dict(build_time=solver.build_time, ipopt_time=ti, shooting_time=ts, ratio=(ti / ts) if ti and ts else None,
                matched=all(r["matched"] for r in rows), problems=rows,
                same_minimum=all(r["shooting_same_minimum"] for r in rows),
                ratio_same_minimum=_ratio_where(rows, "shooting"),
                shift=dict(shooting_time=tf, ratio=(ti / tf) if ti and tf else None,
                           matched=all(r["shift_matched"] for r in rows),
                           same_minimum=all(r["shift_same_minimum"] for r in rows),
                           ratio_same_minimum=_ratio_where(rows, "shift")))


SAME_MINIMUM = 1e-8
"""Two solutions at matched |grad Psi| (<= IPOPT's, ~1e-8) are taken for the same minimum when their costs agree to
this relative gap. At one minimum the cost at |grad Psi| = g differs from the minimum's by O(g^2 / mu): round-off
(test_constraint's shooting and IPOPT agree to 1e-12 at 3e-10); distinct strict minima of a horizon (issue 25d:
N = 40, horizon 3) differ far more. The bench reports the gap itself, so the flag can be read against it."""


def cost_gap(cost, reference):
    """The relative gap (cost - reference) / max(1, |reference|); None if either is not finite."""
    if not (np.isfinite(cost) and np.isfinite(reference)):
        return None
    return float((cost - reference) / max(1.0, abs(reference)))


def _ratio_where(rows, who):
    """IPOPT's median time / the solver's over the problems where it reached IPOPT's minimum (None if none)."""
    same = [r for r in rows if r[f"{who}_same_minimum"]]
    if not same:
        return None
    t_ip, t = _med([r["ipopt_time"] for r in same]), _med([r[f"{who}_time"] for r in same])
    return (t_ip / t) if t_ip and t else None


def bench_dof(quick: bool = False, log=_log) -> dict:
    """The section's measurements (JSON-ready after :func:`fpirhc.bench.common._clean`)."""
    p = dict(QUICK if quick else FULL)
    t0 = time.perf_counter()
    out = dict(settings={k: list(v) if isinstance(v, tuple) else v for k, v in p.items()}, times={}, growth={},
               ipopt={}, ipopt_ratio_dof={}, ipopt_ratio_dof_shift={})
    for order in p["orders"]:
        for N in p["horizons"]:
            key = f"order{order}_N{N}"
            rows = {}
            for D in p["dofs"]:
                log(f"dof: order {order}, N={N}, D={D}: capturing {p['problems']} horizons, timing shooting and transpose")
                probs = capture(D, N, order, p["problems"], p["capture_T"])
                row = dict(nx=probs[0].nx)
                for rule, it in (("shooting", SHOOTING_MAX_ITER), ("transpose", PAPER_ITERATIONS)):
                    sols = [_solve(hp, rule, it) for hp in probs]
                    row[rule] = dict(time=_med([_time_call(lambda hp=hp: _solve(hp, rule, it), p["repeats"],
                                                           min_time=0.05, max_number=200) for hp in probs]),
                                     grad_after=_med([s.grad_after for s in sols]),
                                     grad_before=_med([s.grad_before for s in sols]),
                                     iterations=_med([s.iterations for s in sols]),
                                     statuses=[s.status.value for s in sols])
                row["shooting_stop"] = _readings(probs, p["repeats"], "stop", STOP_RULES)
                row["shooting_indefinite"] = _readings(probs, p["repeats"], "indefinite", INDEFINITE_RULES)
                rows[str(D)] = row
                if order == 2 and D in p["ipopt_dofs"] and _ipopt.available():
                    log(f"dof: IPOPT at matched |grad Psi|, N={N}, D={D}")
                    out["ipopt"].setdefault(f"N{N}", {})[str(D)] = m = _ipopt_matched(probs, p["repeats"])
                    out["ipopt_ratio_dof"].setdefault(f"N{N}", {})[str(D)] = m["ratio"]
                    out["ipopt_ratio_dof_shift"].setdefault(f"N{N}", {})[str(D)] = m["shift"]["ratio"]
            out["times"][key] = rows
            ds = [int(d) for d in rows]
            for rule in ("shooting", "transpose"):
                ts = [rows[str(d)][rule]["time"] for d in ds]
                out["growth"][f"{key}_{rule}"] = dict(endpoints_2_16=_endpoints(ds, ts), fit=_fit(ds, ts))
    if not _ipopt.available():
        out["ipopt"] = dict(skipped=True, reason="casadi not installed (pip install 'fpirhc[bench]')")
    out["total_time"] = time.perf_counter() - t0
    return out


def verdicts(out: dict) -> dict:
    """{target: met} of the section (None where it was not measured)."""
    sec = out.get("dof") or {}
    ratios = [r for byN in sec.get("ipopt_ratio_dof", {}).values() for r in byN.values()]
    ex = [g["endpoints_2_16"] for g in sec.get("growth", {}).values() if g.get("endpoints_2_16") is not None]
    return {"ipopt_ratio_dof": (all(r is not None and r >= 10 for r in ratios) and
                                all(m["matched"] for byN in sec["ipopt"].values() for m in byN.values())) if ratios else None,
            "dof_growth": all(e <= 2.0 for e in ex) if ex else None}


def tables(out: dict) -> list:
    """The section's tables as (title, header, rows): time per solve against D, growth exponents, IPOPT ratios."""
    sec = out.get("dof") or {}
    if not sec.get("times"):
        return []
    rows = []
    for key, byD in sec["times"].items():
        order, N = key[5], key.split("_N")[1]
        for D, r in byD.items():
            sh, tr = r["shooting"], r["transpose"]
            ratio = (tr["grad_after"] / tr["grad_before"]) if tr.get("grad_before") and tr.get("grad_after") is not None else None
            rows.append([order, N, D, r["nx"], _ms(sh["time"]), _num(sh["iterations"], ".0f"), _num(sh["grad_after"], ".1e"),
                         _ms(tr["time"]), _num(ratio, ".3f")])
    out_t = [("per-horizon solve against D (chains; medians)", ["order", "N", "D", "nx", "shooting [ms]", "Newton steps",
                                                               "shooting |grad|", "transpose 21 [ms]",
                                                               "transpose |grad| after / before"], rows)]
    stops = [[key[5], key.split("_N")[1], D, *[v for rule in ("tol", "stall") for v in
                                                (" ".join(str(n) for n in r["shooting_stop"][rule]["steps"]),
                                                 _ms(r["shooting_stop"][rule]["time"]),
                                                 ", ".join(sorted(set(r["shooting_stop"][rule]["statuses"]))))]]
             for key, byD in sec["times"].items() for D, r in byD.items() if "shooting_stop" in r]
    if stops:
        out_t.append(("shooting's stopping rule (optimizer.stop; Newton steps per problem, median time per solve)",
                      ["order", "N", "D", "tol: steps", "tol [ms]", "tol: status", "stall: steps", "stall [ms]",
                       "stall: status"], stops))
    ind = [[key[5], key.split("_N")[1], D, *[v for rule in INDEFINITE_RULES for v in
                                              (" ".join(str(n) for n in r["shooting_indefinite"][rule]["steps"]),
                                               " ".join(_ms(t) for t in r["shooting_indefinite"][rule]["times"]),
                                               ", ".join(sorted(set(r["shooting_indefinite"][rule]["statuses"]))))]]
           for key, byD in sec["times"].items() for D, r in byD.items() if "shooting_indefinite" in r]
    if ind:
        out_t.append(("shooting where an exact step is refused, for inertia or the radius (optimizer.indefinite; "
                      "Newton steps and time per solve [ms], per problem)",
                      ["order", "N", "D", *[f"{rule}: {c}" for rule in INDEFINITE_RULES for c in ("steps", "ms",
                                                                                                   "status")]], ind))
    out_t.append(("growth exponent p (t ~ D^p)", ["solve", "D = 2 -> 16", "least squares, D >= 2"],
                  [[k, _num(g["endpoints_2_16"], ".2f"), _num(g["fit"], ".2f")] for k, g in sec["growth"].items()]))
    ip = [(N, D, m) for N, byD in sec.get("ipopt", {}).items() if isinstance(byD, dict) for D, m in byD.items()]
    if ip:
        out_t.append(("IPOPT against shooting at IPOPT's |grad Psi| (chains, order 2; ipopt_ratio_dof)",
                      ["N", "D", "IPOPT [ms]", "IPOPT iters", "shooting [ms]", "ratio", "matched", "shift [ms]",
                       "shift ratio", "shift matched"],
                      [[N[1:], D, _ms(m["ipopt_time"]), _num(_med([r["ipopt_iterations"] for r in m["problems"]]), ".0f"),
                        _ms(m["shooting_time"]), _num(m["ratio"], ".1f"), "yes" if m["matched"] else "no",
                        *((_ms(m["shift"]["shooting_time"]), _num(m["shift"]["ratio"], ".1f"),
                           "yes" if m["shift"]["matched"] else "no") if "shift" in m else ("-", "-", "-"))]
                       for N, D, m in ip]))
        out_t.append(("which minimum: each problem's cost at IPOPT's solution and the relative gap of shooting's "
                      "(convex, shift) to it; 'same' within SAME_MINIMUM; ratio over the problems at IPOPT's minimum",
                      ["N", "D", "problem", "IPOPT cost", "convex gap", "convex same", "shift gap", "shift same",
                       "ratio (same)", "shift ratio (same)"],
                      [[N[1:], D, i, _num(r.get("ipopt_cost"), ".6g"), _num(r.get("shooting_cost_gap"), ".1e"),
                        _yes(r.get("shooting_same_minimum")), _num(r.get("shift_cost_gap"), ".1e"),
                        _yes(r.get("shift_same_minimum")), _num(m.get("ratio_same_minimum"), ".1f") if i == 0 else "",
                        _num(m.get("shift", {}).get("ratio_same_minimum"), ".1f") if i == 0 else ""]
                       for N, D, m in ip for i, r in enumerate(m["problems"])]))
    return out_t


def _yes(v):
    return "-" if v is None else ("yes" if v else "no")


def _ms(t):
    return "-" if t is None else f"{1e3 * t:.3g}"


def _num(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

"""Per-horizon solver timings: captured fig9 horizons, fpirhc's rules, IPOPT at matched |grad Psi|, and
the closed loop's throughput."""
from __future__ import annotations

import time
import warnings
from statistics import median

import numpy as np

from ..method import _ipopt
from ..runs.simulate import build, simulate_config
from ..method.horizon import HorizonProblem
from ..method.optimizer import OptimizerSettings, solve_horizon
from ..method.plant import free_motion
from ..runs.scenarios import scenario_config

from .common import MATCH_RULES, PAPER_ITERATIONS, PAPER_JACOBIAN_EVERY, SHOOTING_MAX_ITER, SHOOTING_TOL, STEP_RULES, _med, _time_call

def capture_problems(N: int, count: int, T: float, scenario: str = "fig9"):
    """``count`` HorizonProblems of a real closed loop (scenario preset, horizon N, T seconds).

    The loop is run with :func:`fpirhc.simulate_config`; for horizon h the plant state at its first step
    (``q``, ``q'`` of step h K in ``Result.steps``) and the nominal window (free motion of the exact model, as
    ``simulate_config`` builds it) define the problem. Horizons are spread over the run, skipping the first
    (it starts on the nominal). Returns ``(problems, meta)``; ``meta`` holds, per problem, the horizon index, t,
    and the relative mismatch between the recreated and the recorded |grad Psi| at the initial guess.
    """
    cfg = scenario_config(scenario, horizon=N, T=T)
    comp = build(cfg)
    res = simulate_config(cfg)
    n, D, dt = comp.model.order, comp.model.dof, cfg.dt
    if n != 2:
        raise NotImplementedError("capture_problems reads q and q' only (order-2 plants)")
    K = N - n
    _, Znom, _ = free_motion(comp.exact, cfg.T + (cfg.horizon + 1) * dt, dt)
    st, hz = res.steps, res.horizons
    n_h = len(hz)
    if n_h < 2:
        raise ValueError(f"T={T} gives {n_h} horizons for N={N}; need >= 2")
    picks = sorted(set(np.linspace(1, n_h - 1, min(count, n_h - 1)).round().astype(int).tolist()))
    problems, meta = [], []
    for h in picks:
        k0 = h * K
        if k0 >= len(st):
            continue
        z0 = np.array([[st[f"q{j + 1}"].iloc[k0] for j in range(D)], [st[f"d1q{j + 1}"].iloc[k0] for j in range(D)]])
        hp = HorizonProblem(comp.model, z0, Znom[k0:k0 + N, 0, :], dt, comp.costs)
        g0 = float(np.linalg.norm(hp.grad(hp.initial_guess())))
        rec = float(hz["grad_before"].iloc[h])
        problems.append(hp)
        meta.append(dict(horizon=int(h), t=float(hz["t"].iloc[h]), grad_before=g0,
                         reconstruction_error=abs(g0 - rec) / max(abs(rec), 1e-300)))
    return problems, meta


# ---------------------------------------------------------------------------------------------------------
# 2. fpirhc on one horizon
# ---------------------------------------------------------------------------------------------------------
def _solve(problem, rule: str, iterations: int, jacobian_every: int = PAPER_JACOBIAN_EVERY, tol: float | None = None):
    """One horizon solve as the closed loop does it, minus the J^T J eigenvalue record (not part of solving;
    IPOPT's timed call does not include it either)."""
    if rule == "shooting":
        iterations = SHOOTING_MAX_ITER
    settings = OptimizerSettings(rule=rule, iterations=iterations, jacobian_every=jacobian_every,
                                 record_eigenvalues=False, tol=SHOOTING_TOL if tol is None else tol)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return solve_horizon(problem, settings)


def _solve_timed(problem, rule, iterations, repeats):
    """(median time per solve, solution or None, error message or None)."""
    try:
        sol = _solve(problem, rule, iterations)
    except Exception as exc:  # a step rule may fail (e.g. lstsq not converging); record, do not abort
        return None, None, f"{type(exc).__name__}: {exc}"
    t = _time_call(lambda: _solve(problem, rule, iterations), repeats, min_time=0.05, max_number=50)
    return t, sol, None


def bench_fpirhc(N, problems, repeats):
    out = dict(N=N, nx=problems[0].nx, rules={})
    tg, tjf, tjc, ncol = [], [], [], None
    for hp in problems:
        x = hp.initial_guess()
        tg.append(_time_call(lambda: hp.grad(x), repeats))
        tjf.append(_time_call(lambda: hp.jacobian(x, 1e-10, mode="full"), repeats))
        tjc.append(_time_call(lambda: hp.jacobian(x, 1e-10, mode="coloured"), repeats))
        ncol = hp.jacobian(x, 1e-10, mode="coloured")[1]
    out.update(grad_time=_med(tg), jacobian_full_time=_med(tjf), jacobian_coloured_time=_med(tjc),
               jacobian_full_evals=problems[0].nx, jacobian_coloured_evals=ncol)
    for rule in STEP_RULES:
        times, grads, statuses, errors = [], [], [], []
        for hp in problems:
            t, sol, err = _solve_timed(hp, rule, PAPER_ITERATIONS, repeats)
            times.append(t)
            grads.append(sol.grad_after if sol is not None else None)
            statuses.append(sol.status.value if sol is not None else "error")
            if err:
                errors.append(err)
        out["rules"][rule] = dict(time=_med(times), grad_after=_med(grads), times=times, grads_after=grads,
                                  statuses=statuses, errors=errors)
    out["grad_before"] = _med([float(np.linalg.norm(hp.grad(hp.initial_guess()))) for hp in problems])
    return out


# ---------------------------------------------------------------------------------------------------------
# 3./4. IPOPT and the matched comparison
# ---------------------------------------------------------------------------------------------------------
def _match_fpirhc(problem, target, ladder, repeats):
    """fpirhc at |grad Psi| <= target: ``(best, best FPI rule)``.

    ``lm``/``newton`` (J every 10) climb ``ladder``, stopping when the target is met or |grad Psi| stops
    improving (< 10 % per rung); ``shooting`` runs with ``tol = target``. Among the candidates that meet the
    target the fastest wins; if none does, the one with the smallest |grad Psi|. The second value is the same
    choice among the FPI rules alone (so the table can show that they do not get there).
    """
    cands = []
    for rule in MATCH_RULES:
        cand = None
        for it in ladder:
            try:
                sol = _solve(problem, rule, it)
            except Exception:  # noqa: BLE001 - a failed rung ends this rule's climb
                break
            g = sol.grad_after
            if not np.isfinite(g):
                break
            if cand is None or g < 0.9 * cand["grad"]:
                cand = dict(rule=rule, iterations=it, grad=g)
            if g <= target:
                cand = dict(rule=rule, iterations=it, grad=g)
                break
            if cand["iterations"] != it:  # stalled
                break
        if cand is not None:
            c = cand
            c["time"] = _time_call(lambda: _solve(problem, c["rule"], c["iterations"]), repeats,
                                   min_time=0.05, max_number=50)
            cands.append(c)
    sol = _solve(problem, "shooting", SHOOTING_MAX_ITER, tol=target)
    if np.isfinite(sol.grad_after):
        cands.append(dict(rule="shooting", iterations=sol.iterations, grad=sol.grad_after, status=sol.status.value,
                          time=_time_call(lambda: _solve(problem, "shooting", SHOOTING_MAX_ITER, tol=target),
                                          repeats, min_time=0.05, max_number=200)))
    for c in cands:
        c["matched"] = bool(c["grad"] <= target)
    return _pick(cands), _pick([c for c in cands if c["rule"] in MATCH_RULES])


def _pick(cands):
    """The fastest candidate that matched, else the one with the smallest |grad Psi| (None if there is none)."""
    hit = [c for c in cands if c["matched"]]
    if hit:
        return min(hit, key=lambda c: c["time"])
    return min(cands, key=lambda c: c["grad"]) if cands else None


class _IpoptCache:
    """IPOPT solvers per (N, max_iter), built on first use (their build time is not in any solve time)."""

    def __init__(self, model, costs, dt, tol):
        self.model, self.costs, self.dt, self.tol = model, costs, dt, tol
        self.solvers = {}

    def get(self, N, max_iter=None):
        key = (N, max_iter)
        if key not in self.solvers:
            opts = {} if max_iter is None else {"max_iter": int(max_iter)}
            self.solvers[key] = _ipopt.IpoptHorizon(self.model, self.costs, N, self.dt, tol=self.tol,
                                                   warm_start=False, options=opts)
        return self.solvers[key]


def _ipopt_to_level(cache, problem, level, max_scan, repeats):
    """IPOPT stopped by ``max_iter`` at the first iteration whose iterate has |grad Psi| <= level."""
    for k in range(1, max_scan + 1):
        s = cache.get(problem.N, k)
        sol = s.solve(problem)
        g = s.grad_at_solution(problem, sol)["grad"]
        if np.isfinite(g) and g <= level:
            t = _time_call(lambda: s.solve(problem), repeats, min_time=0.05, max_number=200)
            return dict(max_iter=k, grad=g, time=t)
        if sol["status"] != "Maximum_Iterations_Exceeded":  # converged/failed before max_iter: no better iterate
            break
    return dict(max_iter=None, grad=None, time=None)


def bench_ipopt(N, problems, fp, repeats, ladder, tol, max_scan):
    model, costs, dt = problems[0].plant, problems[0].costs, problems[0].dt
    cache = _IpoptCache(model, costs, dt, tol)
    t0 = time.perf_counter()
    solver = cache.get(N)
    build_time = time.perf_counter() - t0
    rows = []
    for hp in problems:
        sol = solver.solve(hp)
        ga = solver.grad_at_solution(hp, sol)
        t = _time_call(lambda: solver.solve(hp), repeats, min_time=0.05, max_number=200)
        m, m_fpi = _match_fpirhc(hp, ga["grad"], ladder, repeats)
        lm21 = fp["rules"]["lm"]["grads_after"][len(rows)]
        lvl = (_ipopt_to_level(cache, hp, lm21, max_scan, repeats) if lm21 is not None and np.isfinite(lm21)
               else dict(max_iter=None, grad=None, time=None))
        lm21_t = fp["rules"]["lm"]["times"][len(rows)]
        rows.append(dict(time=t, grad=ga["grad"], sign=ga["sign"], grad_plus=ga["grad_plus"],
                         grad_minus=ga["grad_minus"], status=sol["status"], success=sol["success"],
                         iterations=sol["iterations"], ipopt_internal_time=sol["ipopt_time"],
                         residual_norm=float(np.linalg.norm(hp.residuals(ga["x"]))), cost=float(hp.cost(ga["x"])),
                         match=m, fpi_match=m_fpi, lm21_grad=lm21, lm21_time=lm21_t, ipopt_to_lm21=lvl))
    # the literal warm start (multipliers lambda = 0 via warm_start_init_point=yes), for the record: not used
    # for the ratio because IPOPT often fails from it (Restoration_Failed), while its default multiplier
    # initialisation from the same primal point converges
    ws = _ipopt.IpoptHorizon(model, costs, N, dt, tol=tol, warm_start=True)
    ws_sol = [ws.solve(hp) for hp in problems]
    lambda0 = dict(statuses=[s_["status"] for s_ in ws_sol],
                   grads=[ws.grad_at_solution(hp, s_)["grad"] for hp, s_ in zip(problems, ws_sol)],
                   times=[s_["time"] for s_ in ws_sol])
    ipopt_time = _med([r["time"] for r in rows])
    matched_time = _med([r["match"]["time"] for r in rows if r["match"]])
    lvl_time = _med([r["ipopt_to_lm21"]["time"] for r in rows])
    lm21_time = _med([r["lm21_time"] for r in rows if r["ipopt_to_lm21"]["time"] is not None])
    return dict(
        N=N, build_time=build_time, time=ipopt_time, grad=_med([r["grad"] for r in rows]),
        iterations=_med([r["iterations"] for r in rows]), statuses=[r["status"] for r in rows],
        lambda_sign=sorted({r["sign"] for r in rows}),
        fpirhc_matched_time=matched_time,
        fpirhc_matched_grad=_med([r["match"]["grad"] for r in rows if r["match"]]),
        fpirhc_matched_rules=[r["match"]["rule"] if r["match"] else None for r in rows],
        fpirhc_matched_iterations=[r["match"]["iterations"] if r["match"] else None for r in rows],
        matched=all(bool(r["match"] and r["match"]["matched"]) for r in rows),
        fpi_matched=all(bool(r["fpi_match"] and r["fpi_match"]["matched"]) for r in rows),
        fpi_best_grad=_med([r["fpi_match"]["grad"] for r in rows if r["fpi_match"]]),
        ratio=(ipopt_time / matched_time) if (ipopt_time and matched_time) else None,
        ipopt_time_to_lm21_level=lvl_time, lm21_time=lm21_time,
        ratio_at_lm21_level=(lvl_time / lm21_time) if (lvl_time and lm21_time) else None,
        multipliers="IPOPT's own initial multiplier estimate (primal start = fpirhc's initial guess)",
        lambda0_warm_start=lambda0, problems=rows)


# ---------------------------------------------------------------------------------------------------------
# 5. closed loop
# ---------------------------------------------------------------------------------------------------------
def bench_closed_loop(T, repeats, **overrides):
    """fig9 (with ``overrides``) for ``T`` simulated seconds: the median wall time over ``repeats`` runs."""
    cfg = scenario_config("fig9", T=T, **overrides)
    walls, steps = [], None
    for _ in range(max(1, repeats)):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            res = simulate_config(cfg)
            walls.append(time.perf_counter() - t0)
        steps = len(res.steps)
    wall = median(walls)
    st = res.steps
    err = float(np.nanmax(np.abs(st[[c for c in st if c.startswith("q") and c[1:].isdigit()]].to_numpy()
                                 - st[[c for c in st if c.startswith("qN")]].to_numpy())))
    return dict(scenario="fig9", horizon=cfg.horizon, iterations=cfg.optimizer.iterations, rule=cfg.optimizer.rule,
                T=T, n_steps=steps, wall=wall, walls=walls, steps_per_second=steps / wall,
                real_time_factor=T / wall, extrapolated_wall_6s=6.0 * wall / T, status=res.status.value,
                wall_per_simulated_second=wall / T, max_tracking_error=err)


# ---------------------------------------------------------------------------------------------------------
# 6. sweep
# ---------------------------------------------------------------------------------------------------------

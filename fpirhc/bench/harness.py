"""Benchmark harness (issue 5): ``python -m fpirhc.bench [--json FILE] [--quick] [--markdown]``.

Measures, in one process and one run, medians over repeats:

1. horizon problems captured from a real fig9 closed loop for N = 6, 10, 20, 40 (the plant state and the
   nominal window of a few horizons, recreated as :class:`~fpirhc.method.horizon.HorizonProblem`; the recreated
   |grad Psi| at the initial guess is checked against the one the run recorded);
2. fpirhc's per-horizon solve time for each step rule at the paper's settings (21 steps, J every 10), the
   |grad Psi| reached, the time per gradient evaluation and per Jacobian (``full`` and ``coloured``), and the
   growth exponent of each from N = 6 to N = 40 (``t ~ N^p``);
3. CasADi + IPOPT solving the same NLP (:mod:`fpirhc.method._ipopt`), built once per N (build time reported
   separately), its solve time and fpirhc's |grad Psi| at IPOPT's solution;
4. ``ipopt_ratio`` per N: IPOPT time / fpirhc time at comparable |grad Psi| (``lm`` or ``newton`` run with
   more and more steps until its |grad Psi| <= IPOPT's, or the best it reaches, flagged ``matched: false``);
   also the reverse comparison: IPOPT stopped (``max_iter``) as soon as it reaches the |grad Psi| that fpirhc's
   ``lm`` reaches in the paper's 21 steps;
5. closed-loop throughput of the fig9 preset (plant steps per second, real-time factor);
6. sweep scaling: a 6-job fig9 sweep with n_jobs = 1 and 2 (through ``python -m fpirhc.sweep`` when it exists
   and works, else joblib over :func:`fpirhc.simulate`; the output says which).

Without CasADi the IPOPT parts are reported as skipped (``"ipopt": {"skipped": true, ...}``).
Progress goes to stderr, the table to stdout, everything measured to ``--json``.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import warnings
from statistics import median

import numpy as np

from .. import __version__
from . import peer
from ..method import _ipopt
from ..runs.simulate import build, simulate_config
from ..method.horizon import HorizonProblem
from ..method.optimizer import ITERATIVE_RULES, OptimizerSettings, solve_horizon
from ..method.plant import free_motion
from ..runs.scenarios import scenario_config
from . import store_bench, sweep_bench

__all__ = ["run", "main", "machine_info", "capture_problems", "to_markdown", "to_text"]

PAPER_ITERATIONS = 21
PAPER_T = 6.0
"""Simulated time of the paper's presets [s]."""
PAPER_JACOBIAN_EVERY = 10
STEP_RULES = ITERATIVE_RULES + ("shooting",)
"""The rules timed per horizon: the paper's FPI rules at 21 steps and fpirhc's shooting Newton to its tol."""
MATCH_RULES = ("lm", "newton")
"""FPI rules climbed up the step ladder for the matched comparison (shooting is run to IPOPT's |grad Psi|)."""
SHOOTING_MAX_ITER = 100
"""Newton-step cap of the shooting rule in the benchmark (it stops at its tolerance, typically after 8-16)."""
SHOOTING_TOL = OptimizerSettings().tol
"""The shooting rule's default tolerance on |grad Psi| (the per-horizon table)."""
SWEEP_PARAM = "optimizer.A"
SWEEP_VALUES = (0.5e-3, 1e-3, 1.5e-3, 2e-3, 2.5e-3, 3e-3)
"""The 6-job sweep: fig9 (N = 6) with six deformation gains. Jobs of equal cost (the gain does not change
the work per horizon), so the speed-up measures the parallel runner, not the job mix."""

SWEEP_MAX_T = 120.0
"""Upper bound of the calibrated simulated time per sweep job [s] (the fig9 preset is 6 s)."""

TARGETS = {
    "real_time_factor": "fig9 closed loop (6 s, N = 6, 21 steps) at least 10x real time",
    "ipopt_ratio_N6": "per-horizon solve at matched |grad Psi| at least 10x faster than IPOPT for N = 6",
    "ipopt_ratio_N40": "still faster than IPOPT at N = 40",
    "growth": "gradient and Jacobian cost growth N = 6 -> 40 no worse than quadratic",
    "sweep_speedup": "6-job sweep speed-up at least 1.7x from 1 to 2 jobs (calibrated jobs; paper-length row in the sweep table)",
}

TARGETS.update(sweep_bench.TARGETS)  # issue 12: the sweep runner and the store
TARGETS.update(store_bench.TARGETS)
SECTIONS = ("horizon", "closed_loop", "peer", "sweep", "store")
"""``--only`` choices: per-horizon + IPOPT, closed-loop throughput, sweep scaling (+ main job), store reads."""

QUICK = dict(horizons=(6, 10), repeats=1, problems=1, capture_T=0.1, closed_loop_T=0.1, match_ladder=(21, 42),
             sweep_job_seconds=0.2, ipopt_max_scan=30, store_sizes=(100, 300))
FULL = dict(horizons=(6, 10, 20, 40), repeats=5, problems=3, capture_T=0.3, closed_loop_T=6.0,
            match_ladder=(21, 42, 84, 168, 336), sweep_job_seconds=4.0, ipopt_max_scan=200,
            store_sizes=store_bench.SIZES)


def _log(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------------------
# machine
# ---------------------------------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git_commit() -> str | None:
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if out.returncode == 0:
            commit = out.stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            return commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def core_fingerprint() -> str:
    """Hash of the package's .py sources: if it changes during a run, workers and the harness measured
    different code (the core is edited in place in an editable install)."""
    from ..runs.store import source_fingerprint

    return source_fingerprint()


def machine_info() -> dict:
    """Cores, CPU model, versions: what the numbers depend on."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = os.cpu_count()
    import joblib
    return dict(cpu_count=os.cpu_count(), affinity_cores=affinity, cpu_model=_cpu_model(),
                platform=platform.platform(), python=platform.python_version(), numpy=np.__version__,
                joblib=joblib.__version__, casadi=_ipopt.casadi_version(), fpirhc=__version__,
                git_commit=_git_commit(), hostname=platform.node(),
                thread_env={k: os.environ[k] for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
                            if k in os.environ},
                load_average=_loadavg(), date_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))


def _loadavg():
    try:
        return list(os.getloadavg())
    except OSError:  # pragma: no cover
        return None


# ---------------------------------------------------------------------------------------------------------
# timing helpers
# ---------------------------------------------------------------------------------------------------------
def _time_call(fn, repeats: int, min_time: float = 0.02, max_number: int = 10000) -> float:
    """Median over ``repeats`` of the per-call wall time; each repeat loops until it lasts >= min_time."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    number = max(1, min(max_number, int(math.ceil(min_time / max(first, 1e-9)))))
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return median(times)


def _med(values):
    vals = [v for v in values if v is not None and np.isfinite(v)]
    return median(vals) if vals else None


def _exponent(t_small, t_large, n_small, n_large):
    if not (t_small and t_large) or n_small == n_large:
        return None
    return math.log(t_large / t_small) / math.log(n_large / n_small)


def _clean(obj):
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ---------------------------------------------------------------------------------------------------------
# 1. horizon problems from a real closed loop
# ---------------------------------------------------------------------------------------------------------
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
    D, K, n = problems[0].D, problems[0].K, problems[0].n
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
def bench_closed_loop(T, repeats):
    cfg = scenario_config("fig9", T=T)
    walls, steps = [], None
    for _ in range(max(1, repeats)):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            res = simulate_config(cfg)
            walls.append(time.perf_counter() - t0)
        steps = len(res.steps)
    wall = median(walls)
    return dict(scenario="fig9", horizon=cfg.horizon, iterations=cfg.optimizer.iterations, rule=cfg.optimizer.rule,
                T=T, n_steps=steps, wall=wall, walls=walls, steps_per_second=steps / wall,
                real_time_factor=T / wall, extrapolated_wall_6s=6.0 * wall / T, status=res.status.value)


# ---------------------------------------------------------------------------------------------------------
# 6. sweep
# ---------------------------------------------------------------------------------------------------------
def _sweep_job(T: float, value: float) -> dict:
    """One job of the joblib sweep (module level so loky workers can import it)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0, c0 = time.perf_counter(), time.process_time()
        res = simulate_config(scenario_config("fig9", T=T, **{SWEEP_PARAM: value}))
        return dict(status=res.status.value, wall=time.perf_counter() - t0, cpu=time.process_time() - c0,
                    pid=os.getpid())


def _sweep_joblib(T, n_jobs, fresh=True):
    """Wall time of the 6 jobs through joblib; ``fresh`` shuts the reusable loky pool down first, so the
    time includes starting the workers (and their imports), as a new sweep does."""
    from joblib import Parallel, delayed
    if fresh and n_jobs > 1:
        try:
            from joblib.externals.loky import get_reusable_executor
            get_reusable_executor().shutdown(wait=True)
        except Exception:  # noqa: BLE001 - best effort; then the pool may be warm
            pass
    t0 = time.perf_counter()
    jobs = Parallel(n_jobs=n_jobs)(delayed(_sweep_job)(T, v) for v in SWEEP_VALUES)
    return time.perf_counter() - t0, jobs


def _sweep_cli(T, n_jobs, rerun=False):
    """Wall of ``python -m fpirhc.sweep`` over the 6 jobs in a fresh store; with ``rerun`` the same command
    is run again on that store (every job cached), whose wall is the runner's fixed cost (``rerun_wall``)."""
    with tempfile.TemporaryDirectory(prefix="fpirhc-bench-") as tmp:
        cmd = [sys.executable, "-m", "fpirhc.sweep", "scenario=fig9", f"T={T}",
               f"{SWEEP_PARAM}=" + ",".join(repr(v) for v in SWEEP_VALUES),
               f"store={os.path.join(tmp, 'store')}", f"hydra.launcher.n_jobs={n_jobs}",
               f"hydra.sweep.dir={os.path.join(tmp, 'multirun')}", f"hydra.run.dir={os.path.join(tmp, 'run')}"]
        import resource
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=1800)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        if out.returncode != 0:
            raise RuntimeError(f"fpirhc.sweep exited {out.returncode}: {out.stderr.strip()[-500:]}")
        rerun_wall = None
        if rerun:
            t1 = time.perf_counter()
            subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=1800, check=True)
            rerun_wall = time.perf_counter() - t1
        n_ok = None
        try:
            from ..runs.store import read_runs
            runs = read_runs(os.path.join(tmp, "store"))
            n_ok = int(len(runs))
        except Exception:  # noqa: BLE001 - the count is informational
            pass
    # cpu: the sweep process and every descendant it waited for (Hydra, loky workers), start-up included
    return wall, dict(command=" ".join(cmd[1:]), runs=n_ok, cpu=cpu, cpu_per_wall=cpu / wall, rerun_wall=rerun_wall)


def bench_sweep(job_seconds, repeats, prefer_cli=True, T=None):
    """6-job sweep with n_jobs = 1 and 2; T calibrated so one job takes about ``job_seconds`` (or given)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_cal = 0.1 if job_seconds is not None and job_seconds < 1.0 else 1.0  # --quick: tiny jobs
        simulate_config(scenario_config("fig9", T=0.02))  # warm: kernels loaded, caches filled
        t0 = time.perf_counter()
        simulate_config(scenario_config("fig9", T=t_cal))
        per_s = (time.perf_counter() - t0) / t_cal
    if T is None:
        T = float(min(SWEEP_MAX_T, max(0.05, round(job_seconds / per_s, 2))))
    method, note = "joblib", ""
    if prefer_cli == "joblib":
        prefer_cli = False
        note = "joblib.Parallel over fpirhc.simulate (the runner's own overhead excluded)"
    elif prefer_cli and importlib.util.find_spec("fpirhc.sweep") is not None:
        try:
            _log("sweep: probing python -m fpirhc.sweep (T=0.02, n_jobs=2)")
            _sweep_cli(0.02, 2)
            method = "fpirhc.sweep"
        except Exception as exc:  # noqa: BLE001 - fall back, and say why
            note = f"fpirhc.sweep failed, used joblib: {exc}"[:600]
    elif prefer_cli:
        note = "fpirhc.sweep not importable; joblib.Parallel over fpirhc.simulate"
    elif not note:
        note = "joblib.Parallel over fpirhc.simulate (chosen: --quick or --sweep-joblib)"
    walls = {1: [], 2: []}
    warm = []
    fixed = {}
    details, cpw = {}, {}
    for n_jobs in (1, 2):
        for r in range(max(1, repeats)):
            _log(f"sweep n_jobs={n_jobs} repeat {r + 1}/{repeats} ({method}, T={T})")
            if method == "fpirhc.sweep":
                w, det = _sweep_cli(T, n_jobs, rerun=(r == 0))
                if det.get("rerun_wall") is not None:
                    fixed[n_jobs] = det["rerun_wall"]
            else:
                w, jobs = _sweep_joblib(T, n_jobs, fresh=True)
                det = dict(job_walls=[j["wall"] for j in jobs], job_cpu=[j["cpu"] for j in jobs],
                           statuses=[j["status"] for j in jobs], workers=len({j["pid"] for j in jobs}),
                           # CPU seconds the jobs got per wall second of the sweep: about n_jobs on an idle
                           # machine; about 1 or less for n_jobs = 2 means no free second core (shared box)
                           cpu_per_wall=sum(j["cpu"] for j in jobs) / w)
                if n_jobs > 1:  # the same sweep again on the now-running pool
                    warm.append(_sweep_joblib(T, n_jobs, fresh=False)[0])
            walls[n_jobs].append(w)
            cpw.setdefault(n_jobs, []).append(det.get("cpu_per_wall"))
            details[n_jobs] = det
    w1, w2 = median(walls[1]), median(walls[2])
    res = dict(method=method, note=note, jobs=len(SWEEP_VALUES), param=SWEEP_PARAM, values=list(SWEEP_VALUES),
               T=T, wall_1=w1, wall_2=w2, walls_1=walls[1], walls_2=walls[2], speedup=w1 / w2,
               cpu_per_wall_1=_med(cpw.get(1, [])), cpu_per_wall_2=_med(cpw.get(2, [])),
               job_seconds_estimate=per_s * T, fixed_1=fixed.get(1), fixed_2=fixed.get(2),
               # measured compute per job: (sweep wall - its cached-rerun wall) / jobs for the CLI, the
               # jobs' own median wall for joblib (both at n_jobs = 1)
               job_seconds=((w1 - fixed[1]) / len(SWEEP_VALUES) if fixed.get(1) is not None else
                            (median(details[1]["job_walls"]) if "job_walls" in details.get(1, {}) else None)),
               details={str(k): v for k, v in details.items()})
    if warm:  # joblib only: wall with the workers already started (not what a new sweep costs)
        res.update(wall_2_warm=median(warm), walls_2_warm=warm, speedup_warm=w1 / median(warm))
    return res


# ---------------------------------------------------------------------------------------------------------
# the whole run
# ---------------------------------------------------------------------------------------------------------
def run(quick=False, horizons=None, repeats=None, problems=None, ipopt=True, sweep=True, sweep_cli=None,
        ipopt_tol=1e-8, closed_loop_T=None, sweep_job_seconds=None, only=None, peer_section=True,
        dompc=True) -> dict:
    """Run the benchmark (the sections in ``only``, default all of :data:`SECTIONS`); returns the JSON-ready dict."""
    p = dict(QUICK if quick else FULL)
    only = tuple(only or SECTIONS)
    if "horizon" not in only:
        p["horizons"] = ()
    if horizons:
        p["horizons"] = tuple(horizons)
    if repeats:
        p["repeats"] = repeats
    if problems:
        p["problems"] = problems
    if closed_loop_T:
        p["closed_loop_T"] = closed_loop_T
    if sweep_job_seconds:
        p["sweep_job_seconds"] = sweep_job_seconds
    t_start = time.perf_counter()
    fingerprint = core_fingerprint()
    out = dict(schema=1, quick=bool(quick), settings=dict(p, iterations=PAPER_ITERATIONS,
                                                         jacobian_every=PAPER_JACOBIAN_EVERY, ipopt_tol=ipopt_tol),
               machine=machine_info(), horizon={}, ipopt={}, targets=dict(TARGETS), sections=list(only))
    have_ipopt = ipopt and _ipopt.available() and "horizon" in only
    if not have_ipopt:
        reason = "disabled (--no-ipopt)" if not ipopt else "not in --only" if "horizon" not in only else \
            "casadi not installed (pip install 'fpirhc[bench]')"
        out["ipopt"] = dict(skipped=True, reason=reason)
        _log(f"IPOPT comparison skipped: {reason}")
    captured = {}
    for N in p["horizons"]:
        _log(f"N={N}: capturing {p['problems']} horizon problems from a fig9 closed loop (T={p['capture_T']})")
        probs, meta = capture_problems(N, p["problems"], p["capture_T"])
        captured[N] = probs
        _log(f"N={N}: fpirhc grad / Jacobian / {', '.join(STEP_RULES)} at {PAPER_ITERATIONS} steps")
        fp = bench_fpirhc(N, probs, p["repeats"])
        fp["problems"] = meta
        out["horizon"][str(N)] = fp
        if have_ipopt:
            _log(f"N={N}: CasADi/IPOPT and the matched comparison")
            out["ipopt"][str(N)] = bench_ipopt(N, probs, fp, p["repeats"], p["match_ladder"], ipopt_tol,
                                               p["ipopt_max_scan"])
    Ns = [int(n) for n in out["horizon"]]
    lo, hi = (min(Ns), max(Ns)) if Ns else (None, None)
    growth = {}
    for key in () if not Ns else ("grad_time", "jacobian_full_time", "jacobian_coloured_time"):
        growth[key] = _exponent(out["horizon"][str(lo)][key], out["horizon"][str(hi)][key], lo, hi)
    for rule in STEP_RULES if Ns else ():
        growth[f"{rule}_solve_time"] = _exponent(out["horizon"][str(lo)]["rules"][rule]["time"],
                                                 out["horizon"][str(hi)]["rules"][rule]["time"], lo, hi)
    out["growth"] = dict(N_from=lo, N_to=hi, exponents=growth)
    if have_ipopt:
        out["ipopt"]["skipped"] = False
        out["ipopt"]["casadi"] = _ipopt.casadi_version()
        out["ipopt_ratio"] = {str(N): out["ipopt"][str(N)]["ratio"] for N in Ns}
        out["ipopt_ratio_at_lm21_level"] = {str(N): out["ipopt"][str(N)]["ratio_at_lm21_level"] for N in Ns}
    else:
        out["ipopt_ratio"] = {str(N): None for N in Ns}
        out["ipopt_ratio_at_lm21_level"] = {str(N): None for N in Ns}
    if "closed_loop" in only:
        _log(f"closed loop: fig9, N=6, T={p['closed_loop_T']}")
        cl = bench_closed_loop(p["closed_loop_T"], p["repeats"])
        out["closed_loop"] = cl
        out["real_time_factor"] = cl["real_time_factor"]
        out["steps_per_second"] = cl["steps_per_second"]
    else:
        out["closed_loop"], out["real_time_factor"], out["steps_per_second"] = None, None, None
    if peer_section and "peer" in only:  # issue 11: N = 100, do-mpc, the shooting closed loop (fpirhc/bench/peer.py)
        peer.run(out, captured, quick, p["repeats"], lambda hp, rule, tol: _solve(hp, rule, PAPER_ITERATIONS, tol=tol),
                 _solve_timed, capture_problems, lambda hp: _IpoptCache(hp.plant, hp.costs, hp.dt, ipopt_tol),
                 have_ipopt, _log, dompc=dompc)
    out["sweep_main_job_speedup"] = out["sweep_main_job_efficiency"] = out["cached_rerun_seconds"] = None
    if sweep and "sweep" in only:
        # --quick measures through joblib (Hydra start-up would dominate its tiny jobs) unless asked otherwise
        sw = bench_sweep(p["sweep_job_seconds"], 1 if quick else min(3, p["repeats"]),
                         prefer_cli=sweep_cli if sweep_cli is not None else not quick)
        out["sweep"] = sw
        out["sweep_speedup"] = sw["speedup"]
        if sw["method"] == "fpirhc.sweep":
            # the paper preset's own length (T = 6 s, well under a second per job): start-up dominates
            _log("sweep: paper-length jobs (T = 6 s)")
            out["sweep_paper_length"] = bench_sweep(None, 1, prefer_cli=True, T=PAPER_T)
            # the same jobs without the runner: parallel compute alone
            out["sweep_joblib"] = bench_sweep(None, min(3, p["repeats"]), prefer_cli="joblib", T=sw["T"])
            out["cached_rerun_seconds"] = sw.get("fixed_2")  # the 6 jobs again, all cached, default launcher
            m = sweep_bench.bench_main_job(min(3, p["repeats"]), log=_log)
            out["sweep_main_job"] = m
            out["sweep_main_job_speedup"], out["sweep_main_job_efficiency"] = m["speedup"], m["efficiency"]
    else:
        out["sweep"] = dict(skipped=True, reason="disabled (--no-sweep)" if not sweep else "not in --only")
        out["sweep_speedup"] = None
    out["store_read_seconds"] = None
    if "store" in only:
        out["store"] = store_bench.bench_store(p["store_sizes"], repeats=min(3, p["repeats"]), log=_log)
        out["store_read_seconds"] = out["store"]["seconds"]
    out["verdicts"] = _verdicts(out)
    out["total_time"] = time.perf_counter() - t_start
    end_fp = core_fingerprint()
    out["code"] = dict(fingerprint_start=fingerprint, fingerprint_end=end_fp, changed_during_run=end_fp != fingerprint)
    out["machine"]["load_average_end"] = _loadavg()
    if end_fp != fingerprint:
        _log("WARNING: fpirhc sources changed during the run; the numbers mix code versions, run again")
    return _clean(out)


def _verdicts(out) -> dict:
    v = {}
    rtf = out.get("real_time_factor")
    v["real_time_factor"] = None if rtf is None else bool(rtf >= 10.0)
    r = out.get("ipopt_ratio", {})
    v["ipopt_ratio_N6"] = None if r.get("6") is None else bool(r["6"] >= 10.0 and out["ipopt"]["6"]["matched"])
    v["ipopt_ratio_N40"] = None if r.get("40") is None else bool(r["40"] > 1.0 and out["ipopt"]["40"]["matched"])
    ex = out["growth"]["exponents"]
    if out["growth"]["N_to"] == out["growth"]["N_from"]:
        v["growth"] = None
    else:
        keys = ("grad_time", "jacobian_coloured_time")
        v["growth"] = all(ex[k] is not None and ex[k] <= 2.0 for k in keys)
    s = out.get("sweep_speedup")
    v["sweep_speedup"] = None if s is None else bool(s >= 1.7)
    v.update(sweep_bench.verdicts(out))
    v.update(store_bench.verdicts(out.get("store_read_seconds") or {}))
    if "peer" in out:
        v.update(peer.verdicts(out))
    return v


# ---------------------------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------------------------
def _f(v, unit="", scale=1.0, fmt="{:.3g}"):
    if v is None:
        return "-"
    return fmt.format(v * scale) + unit


def _rows(out):
    """Tables as (title, header, rows)."""
    tables = []
    Ns = list(out["horizon"])
    # the rules every N has (a JSON from an older fpirhc may lack 'shooting')
    rules = [r for r in STEP_RULES if all(r in out["horizon"][N]["rules"] for N in Ns)]
    hdr = ["N", "nx", "|grad| start", "grad eval", "J full", "J coloured (evals)"] + \
          [_rule_label(r) for r in rules] + [f"{r} |grad|" for r in rules]
    rows = []
    for N in Ns:
        h = out["horizon"][N]
        rows.append([N, h["nx"], _f(h["grad_before"]), _f(h["grad_time"], " us", 1e6),
                     _f(h["jacobian_full_time"], " us", 1e6),
                     _f(h["jacobian_coloured_time"], " us", 1e6) + f" ({h['jacobian_coloured_evals']})"]
                    + [_f(h["rules"][r]["time"], " ms", 1e3) for r in rules]
                    + [_f(h["rules"][r]["grad_after"]) for r in rules])
    if rows:
        tables.append(("fpirhc per horizon (medians; FPI rules at the paper's settings: 21 steps, J every 10; "
                       "shooting to its tol)", hdr, rows))
    ip = out["ipopt"]
    if ip.get("skipped") and "horizon" not in out.get("sections", SECTIONS):
        pass  # not measured in this run (--only)
    elif ip.get("skipped"):
        tables.append(("CasADi/IPOPT", ["status"], [[f"skipped: {ip.get('reason')}"]]))
    else:
        hdr = ["N", "build", "IPOPT solve", "IPOPT iters", "|grad| at IPOPT", "fpirhc matched", "rule x steps",
               "fpirhc |grad|", "matched", "ipopt_ratio", "best FPI rule |grad|", "IPOPT to lm-21 level",
               "lm 21 steps", "ratio at lm-21"]
        rows = []
        for N in Ns:
            r = ip[N]
            rs = sorted({f"{a}x{b}" for a, b in zip(r["fpirhc_matched_rules"], r["fpirhc_matched_iterations"]) if a})
            rows.append([N, _f(r["build_time"], " ms", 1e3), _f(r["time"], " ms", 1e3), _f(r["iterations"]),
                         _f(r["grad"]), _f(r["fpirhc_matched_time"], " ms", 1e3), ",".join(rs) or "-",
                         _f(r["fpirhc_matched_grad"]), "yes" if r["matched"] else "no", _f(r["ratio"]),
                         _f(r.get("fpi_best_grad")) + (" (matched)" if r.get("fpi_matched") else ""),
                         _f(r["ipopt_time_to_lm21_level"], " ms", 1e3), _f(r["lm21_time"], " ms", 1e3),
                         _f(r["ratio_at_lm21_level"])])
        tables.append(("CasADi/IPOPT on the same problems (medians)", hdr, rows))
    ex = out["growth"]["exponents"]
    if ex:
        tables.append((f"growth exponent p (t ~ N^p), N = {out['growth']['N_from']} -> {out['growth']['N_to']}",
                       list(ex), [[_f(ex[k], fmt="{:.2f}") for k in ex]]))
    cl = out["closed_loop"]
    if cl:
        tables.append(("closed loop (fig9 preset)", ["N", "rule", "steps", "T [s]", "wall [s]", "steps/s",
                                                     "real-time factor", "6 s extrapolated"],
                       [[cl["horizon"], f"{cl['rule']} x {cl['iterations']}", cl["n_steps"], _f(cl["T"]),
                         _f(cl["wall"]), _f(cl["steps_per_second"], fmt="{:.0f}"), _f(cl["real_time_factor"]),
                         _f(cl["extrapolated_wall_6s"], " s")]]))
    sw = out["sweep"]
    if sw.get("skipped"):
        tables.append(("sweep", ["status"], [[f"skipped: {sw.get('reason')}"]]))
    else:
        rows = []
        for s in (sw, out.get("sweep_paper_length"), out.get("sweep_joblib")):
            if s:
                rows.append([s["method"], s["jobs"], _f(s["T"], " s") + f" ({_f(s.get('job_seconds'), ' s')})",
                             _f(s["wall_1"], " s"), _f(s["wall_2"], " s"),
                             _f(s["speedup"], fmt="{:.2f}x"), _f(s.get("wall_2_warm"), " s"),
                             _f(s.get("speedup_warm"), fmt="{:.2f}x"),
                             f"{_f(s.get('cpu_per_wall_1'), fmt='{:.2f}')} / {_f(s.get('cpu_per_wall_2'), fmt='{:.2f}')}",
                             f"{_f(s.get('fixed_1'), ' s')} / {_f(s.get('fixed_2'), ' s')}"])
        tables.append((f"sweep scaling (fig9 jobs, {sw['param']} varied; first row is the measured target)",
                       ["via", "jobs", "T per job (compute s)", "wall n_jobs=1", "wall n_jobs=2", "speed-up",
                        "n_jobs=2, workers warm", "speed-up warm", "CPU s per wall s (1 / 2 jobs)",
                        "fixed cost: cached rerun (1 / 2 jobs)"], rows))
    tables += sweep_bench.rows(out) + store_bench.rows(out) + peer.tables(out)
    vr = out["verdicts"]
    tables.append(("targets (issues 5, 11 and 12)", ["target", "met"],
                   [[out["targets"][k], {True: "yes", False: "NO", None: "n/a"}[vr.get(k)]] for k in out["targets"]]))
    return tables


def _rule_label(rule):
    return f"shooting to {SHOOTING_TOL:g}" if rule == "shooting" else f"{rule} {PAPER_ITERATIONS} steps"


def _machine_line(out):
    m = out["machine"]
    return (f"machine: {m['cpu_model']}, cpu_count={m['cpu_count']}, affinity={m['affinity_cores']}; "
            f"Python {m['python']}, numpy {m['numpy']}, casadi {m['casadi'] or 'absent'}, fpirhc {m['fpirhc']} "
            f"({m['git_commit'] or 'no git'}); {m['date_utc']}"
            + (f"; load average {m['load_average'][0]:.2f} at start" if m.get("load_average") else "")
            + (f", {m['load_average_end'][0]:.2f} at end" if m.get("load_average_end") else "")
            + ("; QUICK configuration" if out["quick"] else ""))


def to_markdown(out) -> str:
    lines = [_machine_line(out), ""]
    for title, hdr, rows in _rows(out):
        def cell(v):
            return str(v).replace("|", "\\|")
        lines += [f"**{title}**", "", "| " + " | ".join(map(cell, hdr)) + " |", "|" + "---|" * len(hdr)]
        lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
        lines.append("")
    if out["sweep"].get("note"):
        lines.append(f"Sweep note: {out['sweep']['note']}")
        lines.append("")
    if out.get("code", {}).get("changed_during_run"):
        lines += ["**WARNING: fpirhc sources changed during the run; numbers mix code versions.**", ""]
    return "\n".join(lines)


def to_text(out) -> str:
    lines = [_machine_line(out), ""]
    for title, hdr, rows in _rows(out):
        cells = [list(map(str, hdr))] + [list(map(str, r)) for r in rows]
        w = [max(len(c[i]) for c in cells) for i in range(len(hdr))]
        lines.append(title)
        for k, c in enumerate(cells):
            lines.append("  " + "  ".join(s.rjust(w[i]) for i, s in enumerate(c)))
            if k == 0:
                lines.append("  " + "  ".join("-" * x for x in w))
        lines.append("")
    if out["sweep"].get("note"):
        lines.append(f"sweep note: {out['sweep']['note']}")
    if out.get("code", {}).get("changed_during_run"):
        lines.append("WARNING: fpirhc sources changed during the run; numbers mix code versions")
    lines.append(f"total benchmark time {out['total_time']:.1f} s")
    return "\n".join(lines)


BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def markers(block: str = "main") -> tuple[str, str]:
    """The comment lines delimiting a generated block of BENCHMARKS.md (``main`` is the plain one)."""
    if block == "main":
        return BEGIN, END
    return f"<!-- bench:{block}:begin -->", f"<!-- bench:{block}:end -->"


def update_markdown_file(path, out, block: str = "main") -> None:
    """Replace the text between the bench markers of ``path`` (block ``block``) with the tables of ``out``."""
    BEGIN, END = markers(block)
    with open(path) as f:
        text = f.read()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{path}: markers {BEGIN} ... {END} not found")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    with open(path, "w") as f:
        f.write(head + BEGIN + "\n" + to_markdown(out) + "\n" + END + tail)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fpirhc.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="FILE", help="write every measurement to FILE")
    ap.add_argument("--quick", action="store_true", help="tiny configuration (N 6 and 10, 1 repeat, small T)")
    ap.add_argument("--markdown", action="store_true", help="print Markdown tables (for BENCHMARKS.md)")
    ap.add_argument("--from-json", metavar="FILE", help="do not measure: render the tables of a previous --json")
    ap.add_argument("--update-md", metavar="FILE", help="replace the tables between the bench markers of FILE")
    ap.add_argument("--md-block", default="main", help="which generated block of --update-md FILE (default main)")
    ap.add_argument("--horizons", type=lambda s: [int(v) for v in s.split(",")], help="e.g. 6,10,20,40")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--problems", type=int, help="horizon problems per N")
    ap.add_argument("--closed-loop-T", type=float, help="simulated seconds of the closed-loop throughput run")
    ap.add_argument("--ipopt-tol", type=float, default=1e-8)
    ap.add_argument("--no-ipopt", action="store_true", help="skip the CasADi/IPOPT comparison")
    ap.add_argument("--no-sweep", action="store_true", help="skip the sweep scaling")
    ap.add_argument("--only", type=lambda v: [x for x in v.split(",") if x], metavar="SECTIONS",
                    help=f"run only these sections (comma list of {', '.join(SECTIONS)}), e.g. --only store,sweep")
    ap.add_argument("--no-peer", action="store_true", help="skip the issue-11 section (N = 100, do-mpc, shooting loop)")
    ap.add_argument("--no-dompc", action="store_true", help="skip do-mpc in the issue-11 section")
    ap.add_argument("--sweep-job-seconds", type=float,
                    help="wall seconds one sweep job should take (T is calibrated to it; default 1.5, quick 0.2); "
                         "the runner's fixed start-up cost weighs less on longer jobs")
    ap.add_argument("--sweep-joblib", action="store_const", const=False, dest="sweep_cli",
                    help="measure the sweep with joblib even if fpirhc.sweep exists")
    ap.add_argument("--sweep-cli", action="store_const", const=True, dest="sweep_cli",
                    help="measure the sweep through python -m fpirhc.sweep (default except with --quick)")
    ap.add_argument("--blas-threads", type=int, metavar="N",
                    help="re-run with OPENBLAS/OMP/MKL_NUM_THREADS=N (BLAS threads must be set before numpy loads)")
    a = ap.parse_args(argv)
    bad = sorted(set(a.only or ()) - set(SECTIONS))
    if bad:
        ap.error(f"--only: unknown section(s) {', '.join(bad)}; allowed: {', '.join(SECTIONS)}")
    if a.blas_threads is not None:
        names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
        if any(os.environ.get(k) != str(a.blas_threads) for k in names):
            env = dict(os.environ, **{k: str(a.blas_threads) for k in names})
            args = list(sys.argv[1:] if argv is None else argv)
            sys.stdout.flush()
            os.execve(sys.executable, [sys.executable, "-m", "fpirhc.bench"] + args, env)
    if a.from_json:
        with open(a.from_json) as f:
            out = json.load(f)
    else:
        out = run(quick=a.quick, horizons=a.horizons, repeats=a.repeats, problems=a.problems,
                  ipopt=not a.no_ipopt, sweep=not a.no_sweep, sweep_cli=a.sweep_cli,
                  ipopt_tol=a.ipopt_tol, closed_loop_T=a.closed_loop_T, sweep_job_seconds=a.sweep_job_seconds,
                  only=a.only, peer_section=not a.no_peer, dompc=not a.no_dompc)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1, allow_nan=False)
        _log(f"wrote {a.json}")
    if a.update_md:
        update_markdown_file(a.update_md, out, a.md_block)
        _log(f"updated {a.update_md}")
    print(to_markdown(out) if a.markdown else to_text(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

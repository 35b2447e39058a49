"""The benchmark's settings, targets and shared helpers (timing, machine, JSON cleaning)."""
from __future__ import annotations

import math
import os
import platform
import subprocess
import sys

import time

from statistics import median
from typing import Optional

import numpy as np

from .. import __version__

from ..method import _ipopt

from ..method.optimizer import ITERATIVE_RULES, OptimizerSettings

from . import runner_bench, store_bench, sweep_bench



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
TARGETS.update(runner_bench.TARGETS)  # issue 22: the runner and the store at study size
SECTIONS = ("horizon", "closed_loop", "peer", "sweep", "store", "runner")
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


REFERENCE_JOBS = 40
"""Runs of the host-speed probe (:func:`reference_loop_ms`): fig9, T = 0.3 s, about 0.3 s in all on a quiet core."""


def reference_loop_ms(n: int = REFERENCE_JOBS) -> Optional[float]:
    """The host's speed now: the median compiled-loop time [ms] of ``n`` short fig9 runs (T = 0.3 s) in this process.

    The same work, so the same figure on the same host when it is steady. The bench takes it at its start and end
    (``machine['reference_loop_ms']`` and ``..._end``): a shared host's speed was seen to change 1.6x within an hour
    at a load average under 0.5, which the load does not show; figures of runs taken at different times compare
    only in proportion to it. None with the kernels off (``FPIRHC_NUMBA=0``: no compiled loop to time)."""
    from ..method._compile import ENABLED
    from ..runs.scenarios import scenario_config
    from ..runs.simulate import simulate_config

    if not ENABLED:
        return None
    cfg = scenario_config("fig9", T=0.3)
    simulate_config(cfg)  # the kernels loaded
    return float(median(simulate_config(cfg).loop_time for _ in range(n)) * 1e3)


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

"""Validation of a :class:`~fpirhc.runs.config.SimulationConfig`: types, physical ranges, list lengths, and the
resources a run needs, each refused with a one-line :class:`~fpirhc.runs.config.ConfigError` naming the key.

:func:`validate` checks, beyond the finite values that
:mod:`fpirhc.runs.config` checks by type:

- **ranges** a physical plant needs: masses > 0; springs, dampings, separators and the coupling >= 0 (their
  factors too, so that the approximate model keeps the exact one's signs); sigma, tau > 0; gains and scales > 0;
  ``tracking.Lambda * dt < 2`` (the tracking error's explicit-Euler step 1 - Lambda dt stays inside the unit
  circle); ``optimizer.D`` where the deformation's map still moves (its slope at its fixed point >= 1e-3);
  the costs at the run's bound within float64 with room to square them (J^T J);
- **lengths**: every plant list has exactly ``len(plant.m)`` entries (one per oscillator, or the pattern of a
  sized plant), and ``q0_offset`` / ``qd0_offset`` one per DoF (at most ``max(len(plant.m), plant.dof)`` on the
  sized plants and ``vdp``, which repeat or cut them); a start offset inside ``bound``;
- **resources** (:func:`run_needs`): the memory of a run's records (steps from T/dt, horizons, the horizon's
  dense matrices) must fit in half the machine's memory, and horizons x iterations at most
  :data:`MAX_ITERATIONS` iterations of the horizon solver.

:func:`n_jobs_problem` caps a sweep's worker count at what the machine can run.
"""
from __future__ import annotations

import functools
import math
import os

from ..method.settings import CHAINS, constraint_conflict
from .config import CONTROLLERS, ConfigError, SimulationConfig, _check_finite, _numeric_keys
from .plants import MAX_DOF, PLANTS, SIZED_PLANTS, plant_dof, plant_order

__all__ = ["validate", "run_needs", "stored_bytes", "disk_problem", "n_jobs_problem", "MAX_ITERATIONS", "MEMORY_SHARE", "max_workers",
           "machine_memory", "COST_DECADES"]

MAX_ITERATIONS = 10 ** 9
"""Horizons x optimizer.iterations above this is refused: about 10^9 iterations of the horizon solver are hours
to days of one core at N = 6 (an iteration costs microseconds), far beyond any study here."""
MEMORY_SHARE = 0.5
"""A run whose records and matrices need more than this share of the machine's memory is refused."""
COST_DECADES = 150
"""A cost term (weight x power at the run's bound) may reach 10^150: J^T J squares it and stays finite."""
SLOPE_MIN = 1e-3
"""The deformation's map atanh(tanh(x + D) / 2) must have at least this slope at its fixed point (else the
iteration's steps vanish: |optimizer.D| <= about 3.4)."""
WORKER_MEMORY = 256 * 2 ** 20
"""Memory a sweep worker takes before its first run (numba, numpy, the kernels), for :func:`max_workers`."""
WORKERS_PER_CORE = 8


def _check(cond: bool, msg: str):
    if not cond:
        raise ConfigError(msg)


def validate(config: SimulationConfig) -> SimulationConfig:
    """Check every value; raise :class:`ConfigError` with a one-line message, else return ``config``.

    The scenario name is checked by :func:`fpirhc.runs.scenarios.validate`, which knows the presets.
    """
    c, p = config, config.plant
    for key, kind in _numeric_keys():  # nan / inf / -inf anywhere, whatever its range below
        g, _, name = key.rpartition(".")
        _check_finite(key, getattr(getattr(c, g) if g else c, name), kind)
    _check(c.controller in CONTROLLERS, f"controller={c.controller!r} unknown; allowed: {', '.join(CONTROLLERS)}")
    _check(p.name in PLANTS, f"plant.name={p.name!r} unknown; allowed: {', '.join(PLANTS)}")
    sized = p.name in SIZED_PLANTS
    if sized:
        _check(isinstance(p.dof, int) and not isinstance(p.dof, bool) and 1 <= p.dof <= MAX_DOF,
               f"plant.dof={p.dof!r} outside 1..{MAX_DOF}; allowed: an integer number of oscillators for plant.name={p.name}")
    else:
        _check(p.dof == 0, f"plant.dof={p.dof!r} applies to plant.name=chain or third_order (scenario=chain, "
                           f"third_order) only; plant.name={p.name} takes its size from plant.m")
    dof = plant_dof(p)
    n = plant_order(p.name)
    pattern = len(p.m) if sized else dof  # the sized plants repeat their lists' first len(m) entries
    _check(isinstance(c.horizon, int) and c.horizon >= n + 2,
           f"horizon={c.horizon!r} too short; allowed: an integer >= {n + 2} (order {n} + 2)")
    _check(c.dt > 0, f"dt={c.dt!r} must be > 0")
    _check(c.T > 0, f"T={c.T!r} must be > 0")
    _check(c.T >= c.horizon * c.dt, f"T={c.T} shorter than one horizon ({c.horizon} x dt={c.dt})")
    steps = c.T / c.dt  # a run simulates round(T / dt) plant steps: one T per simulation, so one run id per simulation
    _check(abs(steps - round(steps)) <= 1e-9 * max(1.0, steps),
           f"T={c.T:g} is not a whole number of plant steps of dt={c.dt:g}: use T={round(steps) * c.dt:g}")
    _check(c.bound > 0, f"bound={c.bound!r} must be > 0")
    _check(len(p.m) >= 1, "plant.m has no entries; allowed: one mass per oscillator")
    for name in ("m", "k", "L0", "b", "a", "factor_m", "factor_k", "factor_L0", "factor_b", "factor_a"):
        v = getattr(p, name)
        _check(len(v) >= max(pattern, 1), f"plant.{name} has {len(v)} entries; allowed: {max(pattern, 1)} "
                                          f"({'the pattern: len(plant.m)' if sized else 'one per oscillator'})")
        if len(v) != len(p.m):  # (a plain test: the message is built only when it is raised)
            raise ConfigError(f"plant.{name} has {len(v)} entries; allowed: {len(p.m)}, as plant.m "
                              f"({'the pattern' if sized else 'one per oscillator'}: an entry more would be ignored)")
    _check(all(m > 0 for m in p.m[:pattern]), f"plant.m={p.m} must be positive")
    _plant_ranges(p)
    if p.name == "third_order":
        _check(c.constraint.velocity == "forward", f"constraint.velocity={c.constraint.velocity} needs a second-order "
                                                   f"plant; plant.name=third_order takes 'forward' only")
        _check(p.tau >= c.dt, f"plant.tau={p.tau!r} must be >= dt={c.dt!r} (explicit Euler of the lag)")
        _check(not p.model_error or p.tau * p.factor_tau >= c.dt,
               f"plant.factor_tau={p.factor_tau!r} gives an approximate tau {p.tau * p.factor_tau:g} < dt={c.dt!r}")
    coupled = dof > 1 and p.k12 != 0
    _check(not coupled or p.sigma >= 1,
           f"plant.sigma={p.sigma!r} must be >= 1 (the coupling's derivative) when k12 != 0")
    if p.model_error:  # the approximate model: exact times the factors, checked like the exact one
        _check(all(f > 0 for f in p.factor_m[:pattern]),
               f"plant.factor_m={p.factor_m} must be positive (the approximate masses)")
        _check(not (coupled and p.factor_k12 != 0) or p.sigma * p.factor_sigma >= 1,
               f"plant.factor_sigma={p.factor_sigma!r} gives an approximate sigma {p.sigma * p.factor_sigma:g} < 1 "
               f"(must be >= 1 when k12 != 0)")
    _check(p.name != "coupled_vdp" or len(p.m) == 2, f"plant.m has {len(p.m)} entries; coupled_vdp needs 2 (use vdp_chain)")
    for key in ("q0_offset", "qd0_offset"):  # the sized plants repeat them like their pattern
        v = getattr(c, key)
        need = 1 if sized else dof
        most = max(len(p.m), dof) if sized or p.name == "vdp" else dof
        if not need <= len(v) <= most:
            raise ConfigError(f"{key} has {len(v)} entries; allowed: {need if need == most else f'{need}..{most}'} "
                              f"(one per DoF)")
        if not all(abs(x) < c.bound for x in v):
            raise ConfigError(f"{key}={v} starts outside bound={c.bound:g}")
    k = c.cost
    for key in ("A_c", "A_t", "A_f"):
        _check(getattr(k, key) > 0, f"cost.{key}={getattr(k, key)!r} must be > 0")
    for key in ("alpha_c", "alpha_t", "alpha_f"):
        _check(getattr(k, key) >= 1, f"cost.{key}={getattr(k, key)!r} must be >= 1")
    _check(k.B_u >= 0, f"cost.B_u={k.B_u!r} must be >= 0")
    _check(k.M > 0 or not k.tamed, f"cost.M={k.M!r} must be > 0")
    _check(c.optimizer.lm_mu >= 0, f"optimizer.lm_mu={c.optimizer.lm_mu!r} must be >= 0")
    _cost_ranges(c)
    _deformation_ranges(c)
    _check_grid(c)
    why = run_needs(c)[1]
    _check(not why, why)
    # optimizer, tracking and constraint values are checked when their settings objects are constructed
    conflict = constraint_conflict(c.optimizer, c.constraint)
    _check(not conflict, conflict)
    if c.optimizer.rule == "ipopt":
        from ..method import _ipopt

        _check(_ipopt.available(), "optimizer.rule=ipopt needs casadi: pip install 'fpirhc[bench]'")
    return config


def _check_grid(c: SimulationConfig) -> None:
    """horizon_dt a whole multiple of dt, replan_every within the horizon's span, the modes that need them."""
    _check(c.horizon_dt >= 0 and c.horizon_dt < float("inf"), f"horizon_dt={c.horizon_dt!r} must be >= 0 (0 = dt)")
    ratio = c.horizon_dt / c.dt if c.horizon_dt else 1.0
    _check(round(ratio) >= 1 and abs(ratio - round(ratio)) <= 1e-9 * ratio,
           f"horizon_dt={c.horizon_dt!r} must be a whole multiple of dt={c.dt!r} (or 0 = dt)")
    span = (c.horizon - plant_order(c.plant.name)) * int(round(ratio))  # K horizon steps of r plant steps
    _check(0 <= c.replan_every <= span,
           f"replan_every={c.replan_every!r} outside 1..{span} (the horizon's span in plant steps; 0 = the span)")
    _check(c.T >= (c.replan_every or span) * c.dt,
           f"T={c.T} shorter than one replanning interval ({c.replan_every or span} x dt={c.dt})")
    _check(round(ratio) == 1 or c.tracking.target != "optimized",
           "tracking.target=optimized needs horizon_dt = dt (qOpt lives on the horizon's grid); use estimated")
    _check(c.chain in CHAINS, f"chain={c.chain!r} unknown; allowed: {', '.join(CHAINS)}")
    _check(round(ratio) == 1 or (c.tracking.target != "predicted" and c.chain != "optimized"),
           "tracking.target=predicted and chain=optimized need horizon_dt = dt (qOpt lives on the horizon's grid)")
    _check(c.optimizer.warm_start != "shift" or (c.replan_every or span) % int(round(ratio)) == 0,
           "optimizer.warm_start=shift needs replan_every to be a whole number of horizon steps (horizon_dt / dt)")
    _check(c.tracking.mode != "direct" or c.tracking.target != "nominal",
           "tracking.mode=direct applies the optimised forces; it needs tracking.target=estimated or optimized")




def _plant_ranges(p) -> None:
    """Springs, dampings, separators and the coupling >= 0, their factors too; sigma, tau and their factors > 0."""
    for name in ("k", "b", "a", "factor_k", "factor_b", "factor_a"):
        v = getattr(p, name)
        if not all(x >= 0 for x in v):
            raise ConfigError(f"plant.{name}={v} must be >= 0")
    for name in ("k12", "factor_k12"):
        if not getattr(p, name) >= 0:
            raise ConfigError(f"plant.{name}={getattr(p, name)!r} must be >= 0")
    for name in ("sigma", "tau", "factor_sigma", "factor_tau"):
        if not getattr(p, name) > 0:
            raise ConfigError(f"plant.{name}={getattr(p, name)!r} must be > 0")


def _decades(x: float) -> float:
    return math.log10(x) if x > 0 else -math.inf


def _cost_ranges(c: SimulationConfig) -> None:
    """Each cost term at the run's bound (an error or a force of size ``bound``) within :data:`COST_DECADES`."""
    k, top = c.cost, _decades(max(c.bound, 1.0))
    for scale, power, weight in (("A_c", "alpha_c", None), ("A_t", "alpha_t", None), ("A_f", "alpha_f", "B_u")):
        A, alpha = getattr(k, scale), getattr(k, power)
        inner = alpha * (top - _decades(A)) + (_decades(k.M) if k.tamed else 0.0)
        value = math.log10(math.log1p(10 ** min(inner, 300))) if k.tamed else inner
        w = _decades(k.B_u) if weight else 0.0
        got = inner if inner >= 300 else w + value
        _check(got <= COST_DECADES and inner < 300,
               f"cost.{power}={alpha!r} with cost.{scale}={A!r}{f' and cost.B_u={k.B_u!r}' if weight else ''} gives "
               f"{'a value beyond float64' if inner >= 300 else f'~1e{got:.0f}'} at bound={c.bound:g} (allowed: "
               f"<= 1e{COST_DECADES}, so that J^T J stays finite)")


def _deformation_ranges(c: SimulationConfig) -> None:
    """tracking.A > 0; tracking.Lambda x dt < 2; optimizer.D where the deformation's map still moves."""
    t, o = c.tracking, c.optimizer
    _check(t.A > 0, f"tracking.A={t.A!r} must be > 0 (as optimizer.A)")
    _check(t.Lambda * c.dt < 2, f"tracking.Lambda={t.Lambda!r} x dt={c.dt!r} = {t.Lambda * c.dt:.3g} must be < 2 "
                                f"(the tracking error's Euler step 1 - Lambda dt must stay inside the unit circle)")
    slope = _slope(o.D)
    _check(slope >= SLOPE_MIN, f"optimizer.D={o.D!r} makes the deformation's slope at its fixed point {slope:.2g} "
                               f"(< {SLOPE_MIN:g}: the iteration would not move); allowed: |optimizer.D| <= about 3.4")


@functools.lru_cache(maxsize=64)
def _slope(D: float) -> float:
    """The slope of atanh(tanh(x + D) / 2) at its fixed point (a contraction, slope <= 1/2: 200 steps reach it)."""
    x = 0.0
    for _ in range(200):
        x = math.atanh(math.tanh(x + D) / 2.0)
    th = math.tanh(x + D)
    return (1.0 - th * th) / (2.0 * (1.0 - th * th / 4.0))


@functools.lru_cache(maxsize=1)
def machine_memory() -> int:
    """Bytes of memory this machine has (its cgroup's limit if lower); 0 if unknown."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 0
    for f in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            v = open(f).read().strip()
        except OSError:
            continue
        if v.isdigit() and 0 < int(v) < (total or 1 << 62):
            total = int(v)
    return total


def _layout(c: SimulationConfig) -> tuple:
    """``(D, order, replanning span in plant steps, unknowns a horizon)`` of a run as the closed loop lays it out:
    a horizon every ``replan_every`` plant steps (K r when 0, K = horizon - order constrained points of r = horizon_dt
    / dt plant steps each), q, F and lambda at each of the K points per DoF."""
    D, n = plant_dof(c.plant), plant_order(c.plant.name)
    ratio = round(c.horizon_dt / c.dt) if c.horizon_dt else 1
    K = c.horizon - n
    return D, n, c.replan_every or K * ratio, 3 * K * D


def _record_bytes(c: SimulationConfig, D: int, x_size: int) -> tuple:
    """``(bytes a step, bytes a horizon)`` of a run's records in float64: t, horizon, q, q', qN, r, F per DoF and a
    few more a step; F_opt, lambda_opt, the eigenvalues (if recorded) and the statistics a horizon."""
    return 8 * (8 * D + 4), 8 * (2 * x_size + (x_size if c.optimizer.record_eigenvalues else 0) + 16)


def run_needs(c: SimulationConfig) -> tuple:
    """``(bytes, why not)``: the memory a run's records and matrices need, and '' or the one-line reason it
    cannot run here (too much memory for :data:`MEMORY_SHARE` of :func:`machine_memory`, or more than
    :data:`MAX_ITERATIONS` solver iterations), naming the key to change."""
    D, n, step, x_size = _layout(c)
    per_step, per_horizon = _record_bytes(c, D, x_size)
    steps = c.T / c.dt + 1
    step_bytes = steps * per_step
    if c.controller == "none":
        horizons, x_size, solver = 0.0, 0, 0.0
    else:
        horizons = c.T / (step * c.dt)
        dense = c.optimizer.rule != "shooting" or c.optimizer.record_eigenvalues
        solver = (3 * 8.0 * x_size ** 2) if dense else 64.0 * x_size * n * D
    horizon_bytes = horizons * per_horizon
    nominal = (steps + (c.horizon + 1) * (c.replan_every or 1)) * 8 * n * D
    need = step_bytes + horizon_bytes + nominal + solver
    have = machine_memory()
    if have and need > MEMORY_SHARE * have:
        big = max((step_bytes + nominal, "T"), (horizon_bytes, "T"), (solver, "horizon"))[1]
        key = (f"T={c.T:g} with dt={c.dt:g} ({steps:.3g} steps" + (f", {horizons:.3g} horizons)" if horizons else ")")
               if big == "T" else f"horizon={c.horizon} ({x_size} unknowns a horizon, dense {x_size}^2 matrices)")
        return need, (f"{key} needs ~{_size(need)} of memory, more than {MEMORY_SHARE:.0%} of this machine's "
                      f"{_size(have)}; lower {'T or raise dt' if big == 'T' else 'horizon'}")
    iters = horizons * max(c.optimizer.iterations, 1)
    if iters > MAX_ITERATIONS:
        return need, (f"optimizer.iterations={c.optimizer.iterations} x {horizons:.3g} horizons = {iters:.3g} solver "
                      f"iterations (allowed: <= {MAX_ITERATIONS:.0e}); lower optimizer.iterations or T")
    return need, ""


STORED_FACTOR = 1.5
"""The Parquet bytes a run's records take, as a multiple of their float64 size (an upper estimate: the pages,
the columns not counted; measured 1.3x for steps and 0.5x for horizons, compressed)."""
ROW_BYTES = 16 * 2 ** 10
"""The bytes of a run's runs row, its index copy and its share of its batch's file footers (an upper estimate:
4.4 KiB a run in batches of a sweep; a run alone in its batch takes 43 KiB, a sweep of one job is no disk risk)."""
DISK_SHARE = 0.9
"""A sweep whose new runs would take more than this share of its store's free disk space is refused."""


def stored_bytes(c: SimulationConfig, record: str = "full", record_every: int = 1) -> float:
    """An upper estimate of the bytes one run of ``c`` stores at recording level ``record`` / ``record_every``
    (steps every ``record_every``-th step at ``full``, horizons at ``full`` and ``horizons``, the runs row always)."""
    D, _, step, x_size = _layout(c)
    per_step, per_horizon = _record_bytes(c, D, x_size)
    out = float(ROW_BYTES)
    if record == "full":
        out += STORED_FACTOR * (c.T / c.dt / max(int(record_every), 1) + 1) * per_step
    if record in ("full", "horizons") and c.controller != "none":
        out += STORED_FACTOR * c.T / (step * c.dt) * per_horizon
    return out


def disk_problem(store, need: float, n_new: int, level: str) -> str:
    """'' or why a sweep whose ``n_new`` runs not yet stored need ~``need`` bytes cannot be stored in ``store``
    (more than :data:`DISK_SHARE` of the free space of its disk), in one line."""
    import shutil
    from pathlib import Path

    where = Path(store).absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        return ""
    if need <= DISK_SHARE * free:
        return ""
    return (f"store={store}: the {n_new} run(s) not yet stored would take ~{_size(need)} at {level} (an upper "
            f"estimate), more than {DISK_SHARE:.0%} of the {_size(free)} free on its disk; record fewer steps "
            f"(record_every=K, record=horizons or record=summary) or free space")


def _size(b: float) -> str:
    for unit, k in (("PiB", 2 ** 50), ("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20)):
        if b >= k:
            return f"{b / k:.3g} {unit}"
    return f"{b / 1024:.3g} KiB"


def max_workers() -> int:
    """The most sweep workers this machine can run: :data:`WORKERS_PER_CORE` per core, as many as its memory holds
    at :data:`WORKER_MEMORY` each, and within its process limit (RLIMIT_NPROC) less what already runs."""
    cores = os.cpu_count() or 1
    most = WORKERS_PER_CORE * cores
    mem = machine_memory()
    if mem:
        most = min(most, max(1, mem // WORKER_MEMORY))
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
        if soft != resource.RLIM_INFINITY:
            running = sum(1 for d in os.listdir("/proc") if d.isdigit()) if os.path.isdir("/proc") else 0
            most = min(most, max(1, (soft - running) // 2))
    except (ImportError, OSError, ValueError):
        pass
    return int(max(1, most))


def n_jobs_problem(n_jobs) -> str:
    """'' if a sweep may start ``n_jobs`` workers here, else the one-line reason (``hydra.launcher.n_jobs``)."""
    if not isinstance(n_jobs, int) or isinstance(n_jobs, bool) or n_jobs < 1:
        return ""  # -1 (all cores) and the type are the caller's checks
    most = max_workers()
    if n_jobs <= most:
        return ""
    return (f"hydra.launcher.n_jobs={n_jobs} is more workers than this machine can run (at most {most}: "
            f"{WORKERS_PER_CORE} per core of its {os.cpu_count() or 1}, within its memory and process limit); "
            f"allowed: 1..{most} or -1 (all cores)")

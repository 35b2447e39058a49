"""Searches, not only grids: Hydra's Optuna sweeper over fpirhc's jobs (``hydra/sweeper=optuna``, issue 24).

    python -m fpirhc.sweep hydra/sweeper=optuna hydra.sweeper.n_trials=8 "cost.A_c=interval(0.0005,0.005)" T=0.2

:func:`plan_study` (the driver calls it instead of :func:`fpirhc.runs.prepare.plan` for a search) takes out the
objective keys (``objective=METRIC`` or ``[M1,M2]``: a runs-table column or one of :data:`DERIVED`;
``objective.direction``; ``objective.failed``: the value of a trial whose run is not ok or whose metric is not
finite, default the study's worst so far), checks the search space (finite bounds, low < high, low > 0 on a log scale)
and validates its corners as a grid, and names the study kept in ``<store>/studies/<name>.db``: the same command
resumes it, running only the trials ``hydra.sweeper.n_trials`` still lacks (a trial a killed study left running
is asked again first). Every trial is an ordinary job; its value is read from its runs row (:func:`return_values`,
the launcher's ``JobReturn.return_value``), so a cached trial returns its stored metric. The objective reaches
the jobs' processes in the environment (:data:`OBJECTIVE_ENV`). docs/DESIGN.md section 8.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from .prepare import PROG, SweepError, _merge_sweep, _normalise, plan
from .studies import load_study, resume, studies_dir, study_storage

__all__ = ["is_study", "plan_study", "StudyPlan", "Objective", "return_values", "trial_task", "study_storage",
           "studies_dir", "load_study", "DERIVED", "OBJECTIVE_ENV", "report"]

OBJECTIVE_ENV = "FPIRHC_OBJECTIVE"
LOGGER = logging.getLogger(PROG)
DERIVED = {"fidelity_score": ("fpirhc.results.study:fidelity_score", "maximize"),
           "fidelity_decades": ("fpirhc.results.study:fidelity_decades", "minimize")}
"""Objectives that are not runs-table columns: name -> (``module:function`` of a runs row, default direction).
Named by a dotted path, resolved when a trial's value is read (as Hydra's ``_target_``), so that the runs layer
never imports the results layer that defines them."""
_OWN = ("n_trials", "n_jobs", "storage", "study_name", "direction")
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,100}$")


def _key(a: str) -> str:
    return a.split("=", 1)[0].lstrip("+~")


def _val(a: str) -> str:
    return a.split("=", 1)[1].strip().strip("'\"") if "=" in a else ""


def is_study(args: list) -> bool:
    """True when the command line (or its named sweep) selects ``hydra/sweeper=optuna``."""
    try:
        return any(_key(a) == "hydra/sweeper" and _val(a) == "optuna" for a in _merge_sweep(list(args)))
    except SweepError:
        return False


@dataclass
class Objective:
    """The metrics a trial is scored by, their directions and the value of a trial without one."""

    metrics: list
    directions: list
    failed: list
    store: str = ""
    storage: str = ""
    study: str = ""

    def env(self) -> str:  # json writes +-inf as Infinity and reads it back
        return json.dumps(self.__dict__)

    @classmethod
    def from_env(cls) -> Optional["Objective"]:
        raw = os.environ.get(OBJECTIVE_ENV)
        return cls(**json.loads(raw)) if raw else None


@dataclass
class StudyPlan:
    """A validated search: the overrides for Hydra, the job composer, the study and its objective.

    ``count``: the trials this command runs (``n_trials`` minus those the study already finished);
    ``corners``: the combos the search space was validated on (also the pool's warm-up jobs)."""

    args: list
    composer: object
    count: int
    name: str
    storage: str
    objective: Objective
    n_trials: int
    done: int = 0
    corners: list = field(default_factory=list)
    jobs: Optional[list] = None

    def combos(self):  # as SweepPlan.combos: the jobs the driver may warm the pool with
        return iter(list(c) for c in self.corners)


def _list(v: str) -> list:
    return [x.strip().strip("'\"") for x in v.strip().strip("[]").split(",") if x.strip()]


def _number(key: str, v) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise SweepError(f"{key}: the bounds must be finite numbers, got {v!r}")
    return v


def _corners(o) -> list:
    """The values of search override ``o`` that decide whether the configs of its space are valid."""
    from hydra.core.override_parser.types import IntervalSweep, RangeSweep

    key, v = o.key_or_group, o.value()
    if isinstance(v, IntervalSweep):
        lo, hi = _number(key, v.start), _number(key, v.end)
        if not lo < hi:
            raise SweepError(f"{key}: interval({lo}, {hi}) needs low < high ({o.input_line!r})")
        if set(v.tags) - {"log"}:
            raise SweepError(f"{key}: unknown tag(s) {', '.join(sorted(set(v.tags) - {'log'}))}; allowed: log")
        if "log" in v.tags and lo <= 0:
            raise SweepError(f"{key}: a log-scale interval needs low > 0, got interval({lo}, {hi})")
        return [lo, hi]
    if isinstance(v, RangeSweep):
        lo, hi, step = (_number(key, x) for x in (v.start, v.stop, v.step))
        if step <= 0 or not lo < hi:
            raise SweepError(f"{key}: range({lo}, {hi}, {step}) needs low < high and a step > 0")
        return [lo, hi]  # Optuna's sweeper samples range(a, b) from a to b, both ends included
    return list(o.sweep_iterator())


def _fmt(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else repr(v) if isinstance(v, float) else str(v)


def metric_names(store: str, dof: int = 2) -> set:
    """The objectives a trial can be scored by: the summary metrics of a run (``summarize`` of a 4-step table,
    so the list is the summary's own), ``wall_time``, ``loop_seconds``, the store's numeric runs columns and
    :data:`DERIVED`."""
    import numpy as np

    from ..method.result import summarize

    steps = {"t": np.arange(4.0)}
    for j in range(1, dof + 1):
        for k in ("q", "qN", "F", "d1q", "r", "F_opt", "lam"):
            steps[f"{k}{j}"] = np.arange(4.0) + j
    hz = {"grad_before": np.ones(2), "grad_after": np.ones(2), "eigenvalues": [np.ones(2)] * 2,
          "opt_status": np.array(["ok", "ok"])}
    names = set(summarize(steps, hz, dof, 0.01)) | {"wall_time", "loop_seconds"} | set(DERIVED)
    try:
        from .store import Store
        runs = Store(store).runs()  # a store's own columns (a plant of more DoFs, later metrics)
        names |= {c for c in runs.columns if str(runs[c].dtype).startswith(("float", "int"))}
    except Exception:  # noqa: BLE001 - an empty or new store: the summary's names
        pass
    return names


def _objective(opts: dict, args: list, store: str, dof: int) -> Objective:
    import difflib

    metrics = _list(opts.get("objective", "rms_error")) or ["rms_error"]
    known = metric_names(store, dof)
    for m in metrics:
        if m not in known:
            near = difflib.get_close_matches(m, sorted(known), n=3, cutoff=0.6)
            raise SweepError(f"objective={m!r} is not a runs-table column nor a derived metric"
                             + (f" (did you mean {', '.join(near)}?)" if near else "")
                             + f"; e.g. rms_error, delay_q1, max_abs_F, {', '.join(DERIVED)}")
    raw = opts.get("objective.direction") or next((_val(a) for a in args if _key(a) == "hydra.sweeper.direction"), "")
    dirs = _list(raw) if raw else [DERIVED.get(m, ("", "minimize"))[1] for m in metrics]
    if len(dirs) == 1 and len(metrics) > 1:
        dirs = dirs * len(metrics)
    if len(dirs) != len(metrics) or any(d not in ("minimize", "maximize") for d in dirs):
        raise SweepError(f"objective.direction={raw!r}: one of minimize, maximize for each of {', '.join(metrics)}")
    failed = []
    for d, f in zip(dirs, _list(opts.get("objective.failed", "worst")) * len(metrics)):
        if f == "worst":
            failed.append(None)  # the study's worst so far (:func:`_worst`)
            continue
        try:
            x = float(f)
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            raise SweepError(f"objective.failed={f!r} must be a finite number or worst (nan stops the study; "
                             f"+-inf breaks the multi-objective TPE sampler)")
        failed.append(x)
    return Objective(metrics, dirs, failed[:len(metrics)], store=store)


def plan_study(argv: list, store: str, git_commit: Optional[str] = None, fix: bool = True) -> StudyPlan:
    """Validate a search's command line (module docstring, steps 1-3); raises :class:`SweepError`."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        import optuna  # noqa: F401
        import hydra_plugins.hydra_optuna_sweeper  # noqa: F401
    except ImportError:
        raise SweepError("hydra/sweeper=optuna needs optuna and hydra-optuna-sweeper: "
                         "pip install 'fpirhc[tune]'") from None
    named = next((_val(a) for a in argv if _key(a) == "sweep"), None)
    args = _normalise(_merge_sweep([a for a in argv if a not in ("-m", "--multirun")]))
    opts = {_key(a): _val(a) for a in args if _key(a).split(".")[0] == "objective"}
    bad = sorted(set(opts) - {"objective", "objective.direction", "objective.failed"})
    if bad:
        raise SweepError(f"unknown key {bad[0]!r}; allowed: objective, objective.direction, objective.failed")
    args = [a for a in args if _key(a).split(".")[0] != "objective"]
    last = {_key(a): i for i, a in enumerate(args)}  # the same key twice: the last one wins, as in a grid
    args = [a for i, a in enumerate(args) if last[_key(a)] == i]
    sweeper = {_key(a)[len("hydra.sweeper."):]: _val(a) for a in args if _key(a).startswith("hydra.sweeper.")}
    parser = OverridesParser.create()
    grid, search = [], []
    for a in args:
        try:
            o = parser.parse_overrides([a])[0]
        except HydraException as e:
            raise SweepError(f"cannot parse {a!r}: {' '.join(str(e).split())}") from None
        k = o.key_or_group
        if o.is_sweep_override() and not k.startswith(("hydra.", "hydra/")):
            search.append(k)
            grid.append(f"{o.get_key_element()}=" + ",".join(_fmt(v) for v in _corners(o)))
        elif not (k.startswith("hydra.sweeper.") and k[len("hydra.sweeper."):] in _OWN):
            grid.append(a)
    if not search:
        raise SweepError("hydra/sweeper=optuna needs a search space, e.g. \"cost.A_c=interval(0.0005,0.005)\"")
    ints = {}
    for k in ("n_trials", "n_jobs"):
        v = sweeper.get(k, "20" if k == "n_trials" else "2")
        if not re.fullmatch(r"\d+", v) or int(v) < 1:
            raise SweepError(f"hydra.sweeper.{k}={v!r} must be an integer >= 1")
        ints[k] = int(v)
    sp = plan(grid, store=store, git_commit=git_commit, progress=None)
    dof = max([int(j.config.plant.dof) for j in sp.jobs or []] + [2])
    obj = _objective(opts, args, store, dof)
    what = json.dumps([sorted(a for a in args if not _key(a).startswith(("hydra.", "hydra/", "store"))), obj.metrics])
    name = sweeper.get("study_name") or named or "study-" + hashlib.sha256(what.encode()).hexdigest()[:8]
    if not _NAME.match(name):
        raise SweepError(f"hydra.sweeper.study_name={name!r}: letters, digits, '_', '.', '-' only")
    storage = sweeper.get("storage") or study_storage(store, name)
    obj.storage, obj.study = storage, name
    done, had = resume(storage, name, obj.metrics, obj.directions, fix=fix)
    remaining = max(0, ints["n_trials"] - done)
    keep = [a for a in args if not (_key(a).startswith("hydra.sweeper.") and _key(a)[len("hydra.sweeper."):] in _OWN)]
    seed = sweeper.get("sampler.seed")
    if had and seed is not None and re.fullmatch(r"-?\d+", seed):  # a resumed sampler must not replay its first draws
        keep = [a for a in keep if _key(a) != "hydra.sweeper.sampler.seed"]
        keep.append(f"hydra.sweeper.sampler.seed={int(seed) + had}")
    dirs = obj.directions[0] if len(obj.directions) == 1 else "[" + ",".join(obj.directions) + "]"
    hydra_args = keep + [f"hydra.sweeper.n_trials={max(remaining, 1)}", f"hydra.sweeper.n_jobs={ints['n_jobs']}",
                         f"hydra.sweeper.study_name={name}", f"hydra.sweeper.storage='{storage}'",
                         f"hydra.sweeper.direction={dirs}"]
    return StudyPlan(hydra_args, sp.composer, remaining, name, storage, obj, ints["n_trials"], done,
                     corners=list(sp.combos()) if sp.jobs is not None else [])


# --------------------------------------------------------------------------------------------- trial values
def _derived(name: str):
    mod, fn = DERIVED[name][0].split(":")
    return getattr(importlib.import_module(mod), fn)


def _value(row: Optional[dict], metric: str) -> float:
    if row is None or row.get("status") != "ok":
        return math.nan
    try:
        v = _derived(metric)(row) if metric in DERIVED else row.get(metric)
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _tag_trials(obj: Objective, outcomes: list, penalised: list) -> None:
    """Write each trial's run id, status and whether it got the failed value into its Optuna trial (user
    attributes), matched by the parameters the sweeper launched it with."""
    study = load_study(obj.storage, obj.study)
    if study is None:
        return
    from optuna.trial import TrialState

    if "objective" not in study.user_attrs:
        study.set_user_attr("objective", obj.metrics)
    running = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]
    for o, pen in zip(outcomes, penalised):
        shown = set(o.get("overrides") or [])
        for t in running:
            if all(any(s.split("=", 1)[0].lstrip("+") == k.lstrip("+") and s.endswith(f"={p}") for s in shown)
                   for k, p in t.params.items()):
                for k, x in (("run_id", o.get("run_id")), ("status", o.get("status")), ("job", o.get("num")),
                             ("failed_value", pen)):
                    study._storage.set_trial_user_attr(t._trial_id, k, x)
                running.remove(t)
                break


FALLBACK = 1e12
"""A failed trial's value (+ when minimising, - when maximising) while the study has no ok trial to compare with."""


def _worst(obj: Objective) -> list:
    """Per metric, the worst value among the study's complete trials whose runs were ok (or cached), made worse
    by a tenth of its magnitude (at least 1e-6), so that a failed trial is never tied with an ok one; else
    :data:`FALLBACK`. Finite on purpose: Optuna 2.10's multi-objective TPE turns +-inf into NaN weights."""
    study = load_study(obj.storage, obj.study) if obj.storage else None
    rows = [t.values for t in (study.get_trials(deepcopy=False) if study is not None else [])
            if t.state.name == "COMPLETE" and t.user_attrs.get("status") in ("ok", "cached") and t.values
            and not t.user_attrs.get("failed_value")]
    out = []
    for i, d in enumerate(obj.directions):
        v = [r[i] for r in rows if math.isfinite(r[i])]
        sign = 1.0 if d == "minimize" else -1.0
        w = (max(v) if d == "minimize" else min(v)) if v else None
        out.append(sign * FALLBACK if w is None else w + sign * max(0.1 * abs(w), 1e-6))
    return out


def return_values(outcomes: list) -> list:
    """Each job's ``JobReturn.return_value``: its status (a grid sweep), or, during a search, its objective
    value(s) read from its runs row (a list when there are several metrics); a run that is not ``ok`` or a
    metric that is not finite gets ``objective.failed`` (default: the study's worst so far, :func:`_worst`)."""
    obj = Objective.from_env()
    if obj is None:
        return [str(o.get("status", "lost")) for o in outcomes]
    rows = {}
    rids = [o.get("run_id") for o in outcomes if o.get("run_id") and o.get("status") in ("ok", "cached")]
    if rids:
        from .store import Store
        runs = Store(obj.store).runs(where={"run_id": rids})
        rows = {r["run_id"]: r for r in runs.to_dict("records")}
    out, worst, penalised = [], None, []
    for o in outcomes:
        vals = [_value(rows.get(o.get("run_id")), m) for m in obj.metrics]
        penalised.append(not all(math.isfinite(v) for v in vals))
        if penalised[-1]:
            worst = worst if worst is not None else _worst(obj)
            vals = [v if math.isfinite(v) else (f if f is not None else w) for v, f, w in zip(vals, obj.failed, worst)]
        out.append(vals[0] if len(vals) == 1 else vals)
        shown = " ".join(f"{m}={v:.6g}" for m, v in zip(obj.metrics, vals))
        LOGGER.info(f"trial (job {o.get('num')}) {o.get('status', 'lost'):<8} {' '.join(o.get('overrides') or [])}"
                    f" -> {shown}")
    try:
        _tag_trials(obj, outcomes, penalised)
    except Exception as e:  # noqa: BLE001 - the attributes only help the report; the values are told anyway
        LOGGER.warning(f"could not tag the trials of study {obj.study}: {type(e).__name__}: {e}")
    return out


def trial_task(cfg):
    """The Hydra task of ``python -m fpirhc.sweep``: :func:`fpirhc.runs.task.run_job`, returning the trial's
    objective value during a search (Hydra's serial, submitit and Slurm launchers), its status otherwise."""
    from .task import OUTCOME_FILE, QUEUED, _job_context, run_job

    status = run_job(cfg)
    if Objective.from_env() is None or status == QUEUED:  # queued: a chunk task sets the value once it has run
        return status
    _, _, outdir = _job_context()
    try:
        outcome = json.loads((Path(outdir) / OUTCOME_FILE).read_text())
    except (OSError, TypeError, ValueError):
        outcome = {"status": status}
    return return_values([outcome])[0]


# --------------------------------------------------------------------------------------------- the end
def report(sp: StudyPlan, outcomes: dict, wall: float) -> int:
    """Print this command's trials and the study's best trial (or Pareto front); the sweep's exit code."""
    from optuna.trial import TrialState

    obj = sp.objective
    print(f"[{PROG}] study {sp.name}: {len(outcomes)} trial(s) run now ({wall:.1f}s), {sp.done} before; "
          f"storage {sp.storage}", flush=True)
    counts: dict = {}
    for num, o in sorted(outcomes.items()):  # a row per trial up to 50 (as a grid's summary); the rest: the study
        counts[o.get("status")] = counts.get(o.get("status"), 0) + 1
        if len(outcomes) <= 50 or o.get("status") not in ("ok", "cached", "diverged", "locked"):
            print(f"  job {num:<3} {str(o.get('status')):<8} {o.get('run_id') or '-':<16} "
                  f"{' '.join(o.get('overrides') or [])}", flush=True)
    study = load_study(sp.storage, sp.name)
    if study is not None:
        done = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
        print(f"[{PROG}] study {sp.name}: {len(done)} complete trial(s) of {sp.n_trials}; objective "
              + ", ".join(f"{m} ({d})" for m, d in zip(obj.metrics, obj.directions)), flush=True)
        if done:
            best = [study.best_trial] if len(obj.metrics) == 1 else study.best_trials
            print(f"[{PROG}] " + ("best trial:" if len(best) == 1 and len(obj.metrics) == 1 else
                                  f"Pareto front ({len(best)} trials):"), flush=True)
            for t in best:
                vals = " ".join(f"{m}={v:.6g}" for m, v in zip(obj.metrics, t.values))
                ps = " ".join(f"{k}={_fmt(v)}" for k, v in t.params.items())
                print(f"  trial {t.number:<3} {vals}  {ps}  (run {t.user_attrs.get('run_id', '-')})", flush=True)
    print(f"[{PROG}] " + " / ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: str(kv[0]))),
          flush=True)
    bad = sum(v for k, v in counts.items() if k not in ("ok", "cached", "diverged", "locked"))
    return 1 if bad else 0

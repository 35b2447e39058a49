"""``python -m fpirhc.sweep``: Hydra multirun of fpirhc simulations into a Parquet store.

Usage::

    python -m fpirhc.sweep [sweep=NAME] [store=PATH] [force=true] [key=value ...]

    python -m fpirhc.sweep +horizon=6,10,20                     # 3 jobs, 2 at a time (joblib)
    python -m fpirhc.sweep +horizon=6,10,20 optimizer.iterations=1,21,100 cost.alpha_c=6,8
    python -m fpirhc.sweep scenario=fig5 T=0.5 plant=decoupled tracking=nonadaptive
    python -m fpirhc.sweep sweep=paper T=0.5                    # every paper scenario (sweeps/paper.yaml)
    python -m fpirhc.sweep +horizon=6,10,20 hydra/launcher=serial          # one job at a time
    python -m fpirhc.sweep +horizon=6,10,20 hydra/launcher=submitit_local  # via submitit (local)
    python -m fpirhc.sweep +horizon=6,10,20 hydra/launcher=slurm hydra.launcher.partition=P store=/shared/r

It always runs in Hydra's MULTIRUN mode (no ``-m``). Each comma list is a sweep axis; the jobs are the
cartesian product. A job = ``fpirhc.runs.scenarios.scenario_config(scenario, **the keys you set)``: every key
you do not set keeps the scenario preset's value (default scenario fig9, horizon 6).

Before Hydra starts, every job's config is composed and validated (:func:`prepare`): an unknown key, a
wrong type, ``horizon < 4``, ``dt <= 0``, ``T <= 0``, an unknown scenario, plant or group option stops
everything with a one-line error naming the key and the allowed values, exit code 2, no job started and
the store untouched.

Each job: run id = :func:`fpirhc.store.run_id` of its resolved config; skipped (says ``cached``) if the
store already holds a complete ``ok`` result for it, unless ``force=true``; otherwise it takes the run's
lock, simulates, and writes steps, horizons and finally its ``runs`` row (status ok / diverged / failed,
with the traceback of a failure). Exceptions never leave the job, so one failure does not stop the others.
Each job prints a start and an end line; a single-job sweep shows a progress bar on stderr; the sweep
ends with a summary table and exit code 0 (every job ok, diverged or cached), 1 (a job failed or was
lost) or 2 (bad input).

Store: ``store=PATH``, else env ``FPIRHC_STORE``, else ``results/`` under the launch directory,
resolved when the sweep is launched (Hydra's own logs go to ``multirun/`` as usual; cwd is not changed).

Test-only hooks (do not use for research runs): ``fail_at_horizon=N`` makes a job whose horizon is N raise
instead of simulating; env ``FPIRHC_TEST_WRITE_DELAY=S`` pauses S seconds in the middle of writing each
steps/horizons file (to kill a job mid-write).
"""
from __future__ import annotations

import datetime as _dt
import difflib
import json
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from . import hydra as _hydra
from .config import ConfigError, SimulationConfig, apply_overrides, flatten
from .store import LockHeld, Store, code_fingerprint, git_commit, resolve_store, result_row, run_id

__all__ = ["main", "prepare", "run_job", "Job", "SweepError", "load_sweep", "available_sweeps"]

PROG = "fpirhc.sweep"
OUTCOME_FILE = "fpirhc_job.json"
_PROGRESS_ENV = "FPIRHC_PROGRESS"
_PASSTHROUGH_FLAGS = ("-h", "--help", "--hydra-help", "--version", "--cfg", "-c", "--info", "-i",
                      "--shell-completion", "-sc", "--resolve", "--package", "-p", "--config-path", "-cp",
                      "--config-name", "-cn", "--config-dir", "-cd", "--experimental-rerun")
_GROUPS = ("plant", "cost", "optimizer", "tracking")
_STATUSES = ("ok", "cached", "diverged", "failed")


class SweepError(Exception):
    """Bad input: the message is one line naming the key and the allowed values."""


@dataclass
class Job:
    """One job of a sweep as the driver predicts it (Hydra numbers them in the same order)."""

    num: int
    overrides: list
    config: SimulationConfig
    run_id: str
    outcome: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------- sweeps/
def available_sweeps() -> list[str]:
    return sorted(p.stem for p in _hydra.sweeps_dir().glob("*.yaml"))


def load_sweep(name: str) -> list[str]:
    """The overrides of the named sweep ``sweeps/<name>.yaml`` (key: value in Hydra override syntax)."""
    import yaml

    path = _hydra.sweeps_dir() / f"{name}.yaml"
    if not path.is_file():
        raise SweepError(f"sweep={name!r} unknown; allowed: {', '.join(available_sweeps())}")
    data = yaml.safe_load(path.read_text()) or {}
    params = data.get("params") or {}
    if not isinstance(params, dict):
        raise SweepError(f"sweep={name!r}: {path} needs a 'params:' mapping of key: values")
    out = []
    for k, v in params.items():
        if isinstance(v, (list, tuple)):
            v = ",".join(_fmt(x) for x in v)
        out.append(f"{k}={_fmt(v)}")
    return out


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _bare(key: str) -> str:
    return key.lstrip("+~").split("@")[0]


# --------------------------------------------------------------------------------------------- checks
def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def _hydra_error(e: BaseException) -> str:
    parts = []
    while e is not None and len(parts) < 3:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if first not in parts and "$VALUE" not in first:
            parts.append(first)
        e = e.__cause__ or e.__context__
    return _one_line(": ".join(parts))


def _group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (_hydra.conf_dir() / group).glob("*.yaml"))


_SIM_KEYS = None


def _sim_keys() -> set:
    global _SIM_KEYS
    if _SIM_KEYS is None:
        _SIM_KEYS = set(flatten(SimulationConfig()))
    return _SIM_KEYS


def _values(o) -> list:
    if o.is_sweep_override():
        if not o.is_discrete_sweep():
            raise SweepError(f"{o.key_or_group}: only comma lists and range() sweeps are supported, got {o.input_line!r}")
        return list(o.sweep_iterator())
    return [o.value()]


def _check_override(o):
    """Check one parsed override's key and every value (one-line :class:`SweepError` on bad input)."""
    key = o.key_or_group
    if (key == "hydra" or key.startswith(("hydra.", "hydra/"))) and o.is_sweep_override():
        raise SweepError(f"{o.input_line!r}: sweeping over Hydra's own configuration is not supported")
    if key.startswith("hydra/"):
        from hydra.core.global_hydra import GlobalHydra
        allowed = sorted(GlobalHydra.instance().config_loader().get_group_options(key))
        for v in _values(o):
            if v not in allowed:
                raise SweepError(f"{key}={v!r} unknown; allowed: {', '.join(allowed)}")
        return
    if key == "hydra" or key.startswith("hydra."):
        return
    if o.is_delete():
        raise SweepError(f"{o.input_line!r}: deleting keys is not supported")
    values = _values(o)
    if key in ("store", "force", "progress", "fail_at_horizon"):
        if len(values) != 1:
            raise SweepError(f"{key} takes one value, got the sweep {o.input_line!r}")
        v = values[0]
        if key == "store" and not (isinstance(v, str) and v):
            raise SweepError(f"store={v!r} must be a folder path")
        if key in ("force", "progress") and not isinstance(v, bool):
            raise SweepError(f"{key}={v!r} must be true or false")
        if key == "fail_at_horizon" and (isinstance(v, bool) or not isinstance(v, int)):
            raise SweepError(f"fail_at_horizon={v!r} must be an integer (test-only key)")
        return
    if key == "scenario":
        from .scenarios import SCENARIOS
        for v in values:
            if v not in SCENARIOS:
                raise SweepError(f"scenario={v!r} unknown; allowed: {', '.join(SCENARIOS)}")
        return
    if key in _GROUPS:
        allowed = _group_options(key)
        for v in values:
            if v not in allowed:
                fields = ", ".join(sorted(k.split('.', 1)[1] for k in _sim_keys() if k.startswith(key + ".")))
                raise SweepError(f"{key}={v!r} unknown; allowed: {', '.join(allowed)} (files in conf/{key}/); "
                                 f"or set single values, e.g. {key}.<key>=value with <key> one of: {fields}")
        return
    if key not in _sim_keys():
        runner = ("store", "force", "sweep", "scenario", "progress")
        near = difflib.get_close_matches(key, runner, n=1, cutoff=0.75) if "." not in key else []
        if near:
            raise SweepError(f"unknown config key {key!r} (did you mean {near[0]!r}?); runner keys: "
                             f"{', '.join(runner)}; config keys: see python -m {PROG} --help")
    for v in values:
        if isinstance(v, str) and "${" in v:
            continue  # an interpolation: checked after composition
        try:
            apply_overrides(SimulationConfig(), {key: v})
        except ConfigError as e:
            raise SweepError(str(e)) from None


def _normalise(args: list[str]) -> list[str]:
    """``horizon=N`` -> ``++horizon=N`` (horizon is not in the primary config); others unchanged."""
    out = []
    for a in args:
        k = a.split("=", 1)[0]
        if k in _hydra.ADD_KEYS:
            a = "++" + a
        out.append(a)
    return out


def _merge_sweep(args: list[str]) -> list[str]:
    """Expand ``sweep=NAME`` into its overrides; the user's own overrides of the same key win."""
    sweeps = [a for a in args if a.split("=", 1)[0] == "sweep"]
    rest = [a for a in args if a.split("=", 1)[0] != "sweep"]
    if not sweeps:
        return rest
    if len(sweeps) > 1 or "," in sweeps[0]:
        raise SweepError(f"sweep takes one name, got {' '.join(sweeps)!r}; allowed: {', '.join(available_sweeps())}")
    name = sweeps[0].split("=", 1)[1]
    mine = {_bare(a.split("=", 1)[0]) for a in rest}
    return [a for a in load_sweep(name) if _bare(a.split("=", 1)[0]) not in mine] + rest


def _is_structural(o) -> bool:
    """A group choice (scenario=, plant=, hydra/launcher=) or a Hydra key: needs a real composition."""
    k = o.key_or_group
    return k in ("scenario",) + _GROUPS or k == "hydra" or k.startswith(("hydra.", "hydra/")) or o.package is not None


def _fast_compose(compose, parser, combo, bases: dict):
    """Compose a job as Hydra would, composing once per distinct set of group choices.

    The group choices are composed by Hydra (cached); the plain ``key=value`` overrides are then set on
    a copy with OmegaConf, which applies the same typed schema. Returns None when anything is unusual
    (the caller then composes the whole job with Hydra, which also gives the proper error message).
    """
    import copy

    from omegaconf import OmegaConf, open_dict

    try:
        parsed = [parser.parse_overrides([c])[0] for c in combo]
        structural = tuple(c for c, o in zip(combo, parsed) if _is_structural(o))
        if structural not in bases:
            bases[structural] = compose("config", overrides=list(structural))
        cfg = copy.deepcopy(bases[structural])
        for o in parsed:
            if _is_structural(o):
                continue
            if o.is_delete() or o.is_sweep_override():
                return None
            value = o.value()
            if isinstance(value, (dict, list)) and any(isinstance(v, (dict, list)) for v in
                                                       (value.values() if isinstance(value, dict) else value)):
                return None
            if o.is_add() or o.is_force_add():
                if o.is_add() and OmegaConf.select(cfg, o.key_or_group, default="__absent__") != "__absent__" \
                        and OmegaConf.select(cfg, o.key_or_group) is not None:
                    return None  # Hydra: "Could not append"; let it say so
                with open_dict(cfg):
                    OmegaConf.update(cfg, o.key_or_group, value, merge=False, force_add=True)
            else:
                if OmegaConf.select(cfg, o.key_or_group, default="__absent__") == "__absent__":
                    return None
                OmegaConf.update(cfg, o.key_or_group, value, merge=False)
        return cfg
    except Exception:  # noqa: BLE001 - fall back to a full composition
        return None


def prepare(args: list[str], fast: bool = True) -> tuple[list[str], list[Job]]:
    """Validate a command line; return (the overrides to hand to Hydra, the predicted jobs).

    Raises :class:`SweepError` (one line) on bad input; composes every job (``fast``: Hydra composes each
    distinct set of group choices once, the values are set on copies) and validates its
    :class:`SimulationConfig` with :func:`fpirhc.runs.config.validate`.
    """
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    _hydra.register_configs()
    args = _normalise(_merge_sweep([a for a in args if a not in ("-m", "--multirun")]))
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(_hydra.conf_dir()), version_base="1.3", job_name="fpirhc_sweep"):
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        parsed = []
        for a in args:
            try:
                parsed.append(parser.parse_overrides([a])[0])
            except HydraException as e:
                raise SweepError(f"cannot parse {a!r}: {_hydra_error(e)}") from None
        # the same key twice: the last one wins (as in Hydra's sweeper), and only it is handed over
        last = {}
        for i, o in enumerate(parsed):
            last[_bare(o.key_or_group)] = i
        keep = sorted(last.values())
        parsed = [parsed[i] for i in keep]
        args = [args[i] for i in keep]
        for o in parsed:
            _check_override(o)
        try:
            combos = BasicSweeper.split_arguments(parsed, None)[0]
        except HydraException as e:
            raise SweepError(_hydra_error(e)) from None
        # how each fixed override reads in the job list: as typed (Hydra re-escapes interpolations)
        typed = {}
        for o in parsed:
            if not o.is_sweep_override():
                typed[f"{o.get_key_element()}={o.get_value_element_as_str()}"] = o.input_line
        jobs = []
        bases: dict = {}
        for num, combo in enumerate(combos):
            cfg = _fast_compose(compose, parser, combo, bases) if fast else None
            if cfg is None:
                try:
                    cfg = compose("config", overrides=list(combo))
                except Exception as e:  # noqa: BLE001 - Hydra's composition errors, made one line
                    raise SweepError(f"{_hydra_error(e)} (job {' '.join(combo)})") from None
            try:
                sim = _hydra.job_config(cfg)
            except ConfigError as e:
                raise SweepError(f"{e}" + (f" (job {' '.join(combo)})" if len(combos) > 1 else "")) from None
            shown = [typed.get(c, c) for c in combo if not c.startswith(("hydra.", "hydra/", "store=", "force="))]
            jobs.append(Job(num, shown, sim, run_id(sim)))
    GlobalHydra.instance().clear()
    return args, jobs


# --------------------------------------------------------------------------------------------- jobs
def _now():
    import pandas as pd
    return pd.Timestamp(_dt.datetime.now(_dt.timezone.utc))


class _Bar:
    """Plain-text progress bar on stderr (redrawn in place on a terminal, every 10 % otherwise)."""

    def __init__(self, label: str, width: int = 30):
        self.label, self.width, self.t0, self.last = label, width, time.time(), -1
        self.tty = sys.stderr.isatty()

    def __call__(self, done: int, total: int):
        frac = done / total if total else 1.0
        step = int(frac * 100) if self.tty else int(frac * 10) * 10
        if step == self.last and done != total:
            return
        self.last = step
        n = int(frac * self.width)
        line = (f"{self.label} [{'#' * n}{'.' * (self.width - n)}] {frac * 100:3.0f}% "
                f"{done}/{total} horizons {time.time() - self.t0:.1f}s")
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if done >= total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _metrics(summary: dict) -> str:
    keys = ("rms_error", "delay_q1", "grad_ratio_median")
    return " ".join(f"{k}={summary[k]:.4g}" for k in keys if isinstance(summary.get(k), float))


def _say(msg: str):
    print(f"[{PROG}] {msg}", flush=True)


def _job_context():
    try:
        from hydra.core.hydra_config import HydraConfig
        hc = HydraConfig.get()
        task = [o for o in hc.overrides.task if not o.startswith(("store=", "force="))]
        return int(hc.job.num), task, Path(hc.runtime.output_dir)
    except Exception:  # noqa: BLE001 - called outside Hydra
        return 0, [], None


def run_job(cfg) -> str:
    """Hydra task: one simulation into the store. Never raises; returns the status string."""
    t0 = time.time()
    num, overrides, outdir = _job_context()
    shown = " ".join(overrides) or "(defaults)"
    outcome = {"num": num, "overrides": overrides, "status": "failed", "run_id": None, "pid": os.getpid()}
    try:
        opts = _hydra.runner_options(cfg)
        sim = _hydra.job_config(cfg)
        rid = run_id(sim)
        outcome["run_id"] = rid
        store = Store(opts["store"])
        force = bool(opts["force"])
        code = code_fingerprint()
        if not force and store.is_complete(rid, code):
            outcome["status"] = "cached"
            _say(f"job {num} cached   {shown}: run {rid} already has a complete ok result in {store.path} "
                 f"(force=true recomputes)")
        else:
            if not force and store.is_complete(rid):
                _say(f"job {num} stale    {shown}: run {rid} was computed by other simulation code; recomputing")
            with store.lock(rid, force=force):
                if not force and store.is_complete(rid, code):
                    outcome["status"] = "cached"
                    _say(f"job {num} cached   {shown}: run {rid} completed by another job meanwhile")
                else:
                    outcome.update(_compute(num, shown, sim, rid, store, opts, overrides))
    except LockHeld as e:
        outcome.update(status="locked", error=str(e))
        _say(f"job {num} skipped  {shown}: {e}")
    except Exception as e:  # noqa: BLE001 - a job never raises: the sweep goes on
        outcome.update(status="failed", error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
        _say(f"job {num} failed   {shown}: {type(e).__name__}: {e} (not recorded in the store)")
        sys.stderr.write(outcome["traceback"])
    outcome["wall_time"] = time.time() - t0
    if outdir is not None:
        try:
            outdir.mkdir(parents=True, exist_ok=True)
            tmp = outdir / f".{OUTCOME_FILE}.tmp"
            tmp.write_text(json.dumps(outcome, default=str))
            os.replace(tmp, outdir / OUTCOME_FILE)
        except OSError:
            pass
    return str(outcome["status"])


def _compute(num, shown, sim, rid, store: Store, opts: dict, overrides: list) -> dict:
    from .simulate import simulate_config

    started = _now()
    _say(f"job {num} start    {shown} (run {rid}, pid {os.getpid()})")
    progress = opts.get("progress")
    if progress is None:
        progress = os.environ.get(_PROGRESS_ENV) == "1"
    bar = _Bar(f"[{PROG}] job {num}") if progress else None
    t0 = time.time()
    try:
        fail_at = opts.get("fail_at_horizon")
        if fail_at is not None and sim.horizon == int(fail_at):
            raise RuntimeError(f"forced failure (test-only fail_at_horizon={fail_at})")
        result = simulate_config(sim, progress=bar)
    except Exception as e:  # noqa: BLE001
        tb = traceback.format_exc()
        err = f"{type(e).__name__}: {e}"
        store.write(rid, result_row(sim, None, status="failed", error=err, traceback=tb, started=started,
                                    finished=_now(), overrides=overrides))
        _say(f"job {num} failed   {shown}: {err} (traceback in the runs row; wall {time.time() - t0:.2f}s)")
        return {"status": "failed", "error": err}
    status = result.status.value
    store.write(rid, result_row(sim, result, status=status, error=result.message, started=started,
                                finished=_now(), overrides=overrides), result.steps, result.horizons)
    s = result.summary
    msg = f": {result.message}" if result.message else ""
    _say(f"job {num} {status:<8} {shown} {_metrics(s)} wall {time.time() - t0:.2f}s{msg}")
    return {"status": status, "rms_error": s.get("rms_error"), "error": result.message}


# --------------------------------------------------------------------------------------------- driver
def _quote(v: str) -> str:
    return "'" + v.replace("\\", "\\\\").replace("'", "\\'") + "'"


def _collect(sweep_dir: Path, jobs: list[Job]):
    found = {}
    if sweep_dir.is_dir():
        for p in sweep_dir.rglob(OUTCOME_FILE):
            try:
                d = json.loads(p.read_text())
                found[int(d["num"])] = d
            except (OSError, ValueError, KeyError):
                continue
    for j in jobs:
        j.outcome = found.get(j.num, {"status": "lost", "error": "no outcome: the job was killed or never ran"})


def _summary(jobs: list[Job], store: Path, wall: float) -> int:
    rows = [("job", "status", "run_id", "rms_error", "wall_s", "overrides")]
    for j in jobs:
        o = j.outcome
        rms = o.get("rms_error")
        rows.append((str(j.num), str(o.get("status")), j.run_id,
                     f"{rms:.4g}" if isinstance(rms, (int, float)) else "-",
                     f"{o['wall_time']:.2f}" if isinstance(o.get("wall_time"), (int, float)) else "-",
                     " ".join(j.overrides) or "(defaults)"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    print(f"[{PROG}] summary ({len(jobs)} jobs, {wall:.1f}s, store {store}):", flush=True)
    for r in rows:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    counts = {s: 0 for s in _STATUSES}
    for j in jobs:
        s = j.outcome.get("status")
        counts[s] = counts.get(s, 0) + 1
    print(f"[{PROG}] " + " / ".join(f"{k} {v}" for k, v in counts.items()), flush=True)
    # 'locked': another live job is computing that very run (it reports its own outcome)
    bad = sum(v for k, v in counts.items() if k not in ("ok", "cached", "diverged", "locked"))
    return 1 if bad else 0


def main(argv: Optional[list[str]] = None) -> int:
    """Entry point of ``python -m fpirhc.sweep`` (returns the exit code)."""
    import hydra

    argv = list(sys.argv[1:] if argv is None else argv)
    _hydra.register_configs()
    task = hydra.main(config_path=str(_hydra.conf_dir()), config_name="config", version_base="1.3")(run_job)
    if any(a.split("=", 1)[0] in _PASSTHROUGH_FLAGS for a in argv):
        sys.argv = [PROG] + [a for a in argv if not a.startswith("sweep=")]
        task()
        return 0
    try:
        args, jobs = prepare(argv)
    except SweepError as e:
        print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    user_store = next((a.split("=", 1)[1] for a in args if a.split("=", 1)[0] == "store"), None)
    if user_store is not None:
        user_store = user_store.strip("'\"")
    store = resolve_store(user_store)
    args = [a for a in args if a.split("=", 1)[0] != "store"] + [f"store={_quote(str(store))}"]
    sweep_dir = next((a.split("=", 1)[1] for a in args if a.startswith("hydra.sweep.dir=")), None)
    if sweep_dir is None or "${" in sweep_dir:
        stamp = _dt.datetime.now().strftime("%Y-%m-%d/%H-%M-%S-%f")
        sweep_dir = str(Path("multirun", stamp).absolute())
        args = [a for a in args if not a.startswith("hydra.sweep.dir=")] + [f"hydra.sweep.dir={_quote(sweep_dir)}"]
    sweep_dir = Path(sweep_dir.strip("'\"")).absolute()
    saved = {k: os.environ.get(k) for k in ("FPIRHC_GIT_COMMIT", _PROGRESS_ENV)}
    saved_argv = sys.argv
    os.environ["FPIRHC_GIT_COMMIT"] = git_commit() or ""
    os.environ[_PROGRESS_ENV] = "1" if len(jobs) == 1 else "0"
    ids = {j.run_id for j in jobs}
    dup = f" ({len(jobs) - len(ids)} duplicate configs)" if len(ids) < len(jobs) else ""
    print(f"[{PROG}] {len(jobs)} job(s){dup} -> store {store}; Hydra logs {sweep_dir}", flush=True)
    t0 = time.time()
    hydra_code = 0
    try:
        sys.argv = [PROG] + args
        task()
    except SystemExit as e:  # Hydra reports its own errors and exits 1
        hydra_code = 1 if e.code not in (0, None) else 0
    finally:
        sys.argv = saved_argv
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    _collect(sweep_dir, jobs)
    return max(_summary(jobs, store, time.time() - t0), hydra_code)


if __name__ == "__main__":
    # run as fpirhc.sweep (not __main__) so that launchers pickle run_job by reference
    from fpirhc.sweep import main as _main

    sys.exit(_main())

"""``python -m fpirhc.sweep``: Hydra multirun of fpirhc simulations into a Parquet store.

Usage::

    python -m fpirhc.sweep [sweep=NAME] [store=PATH] [force=true] [key=value ...]

    python -m fpirhc.sweep +horizon=6,10,20                     # 3 jobs, 2 at a time (pool launcher)
    python -m fpirhc.sweep +horizon=6,10,20 optimizer.iterations=1,21,100 cost.alpha_c=6,8
    python -m fpirhc.sweep scenario=fig5 T=0.5 plant=decoupled tracking=nonadaptive
    python -m fpirhc.sweep sweep=paper T=0.5                    # every paper scenario (sweeps/paper.yaml)
    python -m fpirhc.sweep +horizon=6,10,20 hydra/launcher=serial          # one job at a time
    python -m fpirhc.sweep +horizon=6,10,20 hydra.launcher.backend=dask    # a dask LocalCluster
    python -m fpirhc.sweep +horizon=6,10,20 hydra/launcher=submitit_local  # via submitit (local)
    python -m fpirhc.sweep +horizon=6,10,20 hydra/launcher=slurm hydra.launcher.partition=P store=/shared/r

It always runs in Hydra's MULTIRUN mode (no ``-m``). Each comma list is a sweep axis; the jobs are the
cartesian product. A job = ``fpirhc.runs.scenarios.scenario_config(scenario, **the keys you set)``: every key
you do not set keeps the scenario preset's value (default scenario fig9, horizon 6).

Before Hydra starts, every job's config is composed and validated (:func:`prepare`): an unknown key, a
wrong type, ``horizon < 4``, ``dt <= 0``, ``T <= 0``, an unknown scenario, plant or group option stops
everything with a one-line error naming the key and the allowed values, exit code 2, no job started and
the store untouched; so do a store path that cannot be written and a bad launcher setting
(``hydra.launcher.n_jobs=0``). ``--help`` (with any overrides) shows every key with the value a job would run
with: ``python -m fpirhc.sweep scenario=fig5 --help``.

Each job: run id = :func:`fpirhc.store.run_id` of its resolved config; skipped (says ``cached``) if the
store already holds a complete ``ok`` result for it whose files verify against the checksums in its runs row,
unless ``force=true`` (a damaged, truncated or missing file: the job says ``stale`` and why); otherwise it takes the run's
lock, simulates, and writes steps, horizons and finally its ``runs`` row (status ok / diverged / failed,
with the traceback of a failure). Exceptions never leave the job, so one failure does not stop the others.
Each job logs a start and an end line (:mod:`logging`, logger ``fpirhc.sweep``: stdout and the job's log);
a multi-job sweep shows a sweep progress bar on stderr (jobs done / total, elapsed, ETA), a single-job
sweep the job's horizons; the sweep ends with a summary table, rebuilds the store's runs index
(:mod:`fpirhc.runs.index`) and exits 0 (every job ok, diverged or cached, or locked by another job that has
stored the run by the end), 1 (a job failed or was lost), 2 (bad input) or 3 (only runs locked by other live
jobs are missing: rerun when those end).

Launchers (``hydra/launcher=``): ``parallel`` (default: ``hydra_plugins.fpirhc_launcher``'s pool launcher,
:mod:`fpirhc.runs.launcher`: the configs composed here, on a persistent joblib pool, no ``.hydra`` per
job), ``serial``, ``submitit_local``, ``slurm`` (submitit; ``hydra.launcher.chunk_size`` configs per array
task). The job itself is :func:`fpirhc.runs.jobs.execute` under every launcher.

Store: ``store=PATH``, else env ``FPIRHC_STORE``, else ``results/`` under the launch directory,
resolved when the sweep is launched (Hydra's own logs go to ``multirun/`` as usual; cwd is not changed).

Test-only hooks (do not use for research runs): ``fail_at_horizon=N`` makes a job whose horizon is N raise
instead of simulating; env ``FPIRHC_TEST_WRITE_DELAY=S`` pauses S seconds in the middle of writing each
steps/horizons file (to kill a job mid-write).
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional

from . import hydra as _hydra
from .task import OUTCOME_FILE, run_job
from .prepare import PROG, Job, SweepError, _one_line, available_sweeps, load_sweep, plan, prepare
from .store import Store, check_writable, code_fingerprint, git_commit, resolve_store
from . import tune as _tune
from .warm import _LOOK_AHEAD, _arg, start_pool_early

__all__ = ["main", "prepare", "run_job", "Job", "SweepError", "load_sweep", "available_sweeps"]

_PROGRESS_ENV = "FPIRHC_PROGRESS"
_PASSTHROUGH_FLAGS = ("-h", "--help", "--hydra-help", "--version", "--cfg", "-c", "--info", "-i",
                      "--shell-completion", "-sc", "--resolve", "--package", "-p", "--config-path", "-cp",
                      "--config-name", "-cn", "--config-dir", "-cd", "--experimental-rerun")
_STATUSES = ("ok", "cached", "diverged", "failed")


def _quote(v: str) -> str:
    return "'" + v.replace("\\", "\\\\").replace("'", "\\'") + "'"


def _collect(sweep_dir: Path, found: dict) -> dict:
    """The outcomes of the jobs: the pool launcher's, else the outcome files Hydra's launchers' jobs wrote."""
    found = dict(found)
    if sweep_dir.is_dir():
        for p in sweep_dir.rglob(OUTCOME_FILE):
            try:
                d = json.loads(p.read_text())
                found.setdefault(int(d["num"]), d)
            except (OSError, ValueError, KeyError):
                continue
    return found


FULL_TABLE = 50
"""A sweep of at most this many jobs prints a row per job; a larger one the counts and the jobs that did not
end ok, cached or diverged (all rows go to ``<sweep dir>/jobs.csv``)."""
_LOST = {"status": "lost", "error": "no outcome: the job was killed or never ran"}


def _rows(plan, outcomes: dict):
    from .compose import shown_overrides

    for num, combo in enumerate(plan.combos()):
        o = outcomes.get(num, _LOST)
        shown = o.get("overrides") or shown_overrides(combo)
        yield num, o, " ".join(shown) or "(defaults)"


def _row(num, o, shown) -> tuple:
    rms = o.get("rms_error")
    return (str(num), str(o.get("status")), str(o.get("run_id") or "-"),
            f"{rms:.4g}" if isinstance(rms, (int, float)) and rms == rms else "-",
            f"{o['wall_time']:.2f}" if isinstance(o.get("wall_time"), (int, float)) else "-", shown)


def _summary(plan, outcomes: dict, store: Path, wall: float, sweep_dir: Path) -> int:
    header = ("job", "status", "run_id", "rms_error", "wall_s", "overrides")
    counts = {s: 0 for s in _STATUSES}
    shown_rows, csv_path = [header], None
    big = plan.count > FULL_TABLE
    if big:
        import csv

        sweep_dir.mkdir(parents=True, exist_ok=True)
        csv_path = sweep_dir / "jobs.csv"
        f = open(csv_path, "w", newline="")
        w = csv.writer(f)
        w.writerow(header + ("error",))
    try:
        for num, o, shown in _rows(plan, outcomes):
            st = o.get("status")
            counts[st] = counts.get(st, 0) + 1
            r = _row(num, o, shown)
            if big:
                w.writerow(r + (" ".join(str(o.get("error") or "").split())[:300],))
                if st not in ("ok", "cached", "diverged") and len(shown_rows) <= 20:
                    shown_rows.append(r)
            else:
                shown_rows.append(r)
    finally:
        if big:
            f.close()
    widths = [max(len(r[i]) for r in shown_rows) for i in range(len(header))]
    what = f"{plan.count} jobs" + (f"; every job's row in {csv_path}; the jobs that did not end ok, cached or "
                                    f"diverged" if big else "")
    print(f"[{PROG}] summary ({what}, {wall:.1f}s, store {store}):", flush=True)
    if len(shown_rows) > 1 or not big:
        for r in shown_rows:
            print("  " + "  ".join(c.ljust(wd) for c, wd in zip(r, widths)).rstrip())
    print(f"[{PROG}] " + " / ".join(f"{k} {v}" for k, v in counts.items()), flush=True)
    # 'locked': another live job is computing that very run (it reports its own outcome)
    bad = sum(v for k, v in counts.items() if k not in ("ok", "cached", "diverged", "locked"))
    if bad:
        return 1
    return LOCKED_EXIT if _locked_not_stored(outcomes, store) else 0


LOCKED_EXIT = 3
"""Exit code of a sweep whose only shortfall is runs other live jobs hold and have not stored yet."""


LOCKED_WAIT = 3600.0
"""Seconds the end of a sweep waits for the runs other live jobs hold (they are computing them)."""


def _locked_not_stored(outcomes: dict, store: Path, wait: float = None) -> int:
    """How many of the ``locked`` jobs' runs the store lacks once their holders are done (said in one line).

    A run another live job holds is being computed: the sweep waits (at most :data:`LOCKED_WAIT`; Ctrl-C stops
    the wait) until it is stored or its lock is no longer honoured (the holder ended without storing it, died,
    or let its lease run out). Only the runs still missing then count.
    """
    from .locks import is_held

    rids = {o.get("run_id") for o in outcomes.values() if o.get("status") == "locked"} - {None}
    if not rids:
        return 0
    s = Store(store)

    def missing_now() -> list:
        try:
            rows = s.catalog().rows
        except Exception:  # noqa: BLE001 - an unreadable store: none can be called stored
            rows = {}
        return sorted(r for r in rids if (rows.get(r) or {}).get("status") not in ("ok", "diverged"))

    missing, deadline, said = missing_now(), time.time() + (LOCKED_WAIT if wait is None else wait), False
    try:
        while missing and time.time() < deadline and any(is_held(s._lockfile(r)) for r in missing):
            if not said:
                print(f"[{PROG}] waiting for {len(missing)} run(s) other live jobs are computing (their locks are "
                      f"held; Ctrl-C stops waiting)", flush=True)
                said = True
            time.sleep(0.5)
            missing = missing_now()
    except KeyboardInterrupt:
        pass
    missing = missing_now()
    if missing:
        print(f"[{PROG}] {len(missing)} locked run(s) not in the store (their lock's holder ended without storing "
              f"them, or is still computing them after the wait; rerun to compute or reuse them): "
              f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''} (exit {LOCKED_EXIT})", flush=True)
    return len(missing)


def _compact(store: Path):
    """Rebuild the store's runs index at the end of the sweep (a failure only warns: the runs are safe)."""
    from .index import compact

    if not (store / "runs").is_dir():
        return
    try:
        compact(store)
    except Exception as e:  # noqa: BLE001
        print(f"[{PROG}] warning: could not rebuild the runs index of {store}: {type(e).__name__}: {e}",
              file=sys.stderr, flush=True)


def main(argv: Optional[list[str]] = None) -> int:
    """Entry point of ``python -m fpirhc.sweep`` (returns the exit code)."""
    import hydra

    from . import launcher as _launcher

    cli = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    _hydra.register_configs()
    task = hydra.main(config_path=str(_hydra.conf_dir()), config_name="config", version_base="1.3")(_tune.trial_task)
    if any(a in ("-h", "--help") for a in argv):
        try:
            rest = [a for a in argv if a not in ("-h", "--help")]
            sp = _tune.plan_study(rest, str(resolve_store(_arg(_merge_store(rest), "store"))), fix=False) \
                if _tune.is_study(rest) else plan(rest)
            jobs = sp.jobs if sp.jobs is not None else [_first_job(sp)]
            print(_hydra.help_text(sp.args, jobs, count=sp.count))
        except SweepError as e:
            print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr, flush=True)
            return 2
        return 0
    if any(a.split("=", 1)[0] in _PASSTHROUGH_FLAGS for a in argv):
        sys.argv = [PROG] + [a for a in argv if not a.startswith("sweep=")]
        task()
        return 0
    store = resolve_store(_arg(_merge_store(argv), "store"))
    commit = git_commit() or ""
    study = _tune.is_study(argv)  # hydra/sweeper=optuna: a search (fpirhc.runs.tune), not a grid
    try:
        if study:
            sp = _tune.plan_study(argv, store=str(store), git_commit=commit)
        else:
            sp = plan(argv, store=str(store), git_commit=commit, progress=None)
    except SweepError as e:
        print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    args = sp.args
    store = resolve_store(_arg(args, "store"))
    sp.composer.store = str(store)
    if sp.count == 1:
        sp.composer.progress = True
    why = check_writable(store)
    if why:
        print(f"{PROG}: error: store={store} cannot be written: {why}", file=sys.stderr, flush=True)
        return 2
    why = "" if study else _disk_problem(sp, store)
    if why:
        print(f"{PROG}: error: {why}", file=sys.stderr, flush=True)
        return 2
    if study:  # the study's SQLite file goes beside the runs (a mistyped study is refused above, nothing made)
        _tune.studies_dir(store).mkdir(parents=True, exist_ok=True)
    args = [a for a in args if a.split("=", 1)[0] != "store"] + [f"store={_quote(str(store))}"]
    sweep_dir = next((a.split("=", 1)[1] for a in args if a.startswith("hydra.sweep.dir=")), None)
    if sweep_dir is None or "${" in sweep_dir:
        stamp = _dt.datetime.now().strftime("%Y-%m-%d/%H-%M-%S-%f")
        sweep_dir = str(Path("multirun", stamp).absolute())
        args = [a for a in args if not a.startswith("hydra.sweep.dir=")] + [f"hydra.sweep.dir={_quote(sweep_dir)}"]
    sweep_dir = Path(sweep_dir.strip("'\"")).absolute()
    saved = {k: os.environ.get(k) for k in ("FPIRHC_GIT_COMMIT", _PROGRESS_ENV, _tune.OBJECTIVE_ENV)}
    saved_argv = sys.argv
    os.environ["FPIRHC_GIT_COMMIT"] = commit
    os.environ[_PROGRESS_ENV] = "1" if sp.count == 1 else "0"
    if study:
        sp.objective.store = str(store)
        os.environ[_tune.OBJECTIVE_ENV] = sp.objective.env()
    dup = ""
    if sp.jobs is not None:
        ids = {j.run_id for j in sp.jobs}
        dup = f" ({len(sp.jobs) - len(ids)} duplicate configs)" if len(ids) < len(sp.jobs) else ""
    what = f"study {sp.name}: {sp.count} trial(s) to run ({sp.done} of {sp.n_trials} done before)" if study else \
        f"{sp.count} job(s){dup}"
    print(f"[{PROG}] {what} -> store {store}; Hydra logs {sweep_dir}", flush=True)
    t0 = time.time()
    hydra_code = 0
    with _launcher.prepared(sp.composer) as outcomes:
        try:
            start_pool_early(args, _first_specs(sp, store))
            sys.argv = [PROG] + args
            if sp.count:  # a study with every trial done already only reports
                with _hydra.known_mode(args):
                    task()
        except SystemExit as e:  # Hydra reports its own errors and exits 1
            hydra_code = 1 if e.code not in (0, None) else 0
        except KeyboardInterrupt:  # Ctrl-C: what finished is stored; the summary below says what did not run
            hydra_code = INTERRUPTED_EXIT
        finally:
            sys.argv = saved_argv
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        found = _collect(sweep_dir, outcomes)
    _compact(store)
    if study:
        code = max(_tune.report(sp, found, time.time() - t0), hydra_code)
    else:
        code = max(_summary(sp, found, store, time.time() - t0, sweep_dir), hydra_code)
    if hydra_code == INTERRUPTED_EXIT:
        print(f"[{PROG}] interrupted (exit {INTERRUPTED_EXIT}): the runs finished are stored; the same command "
              f"again reuses them and runs the rest", file=sys.stderr, flush=True)
    if cli:
        _launcher.shutdown()  # the process ends: stop the idle pool workers now rather than at exit
    return code


INTERRUPTED_EXIT = 130
"""The exit code of a sweep stopped by Ctrl-C (SIGINT), as a shell reports a process killed by it (128 + 2)."""


NO_DISK_CHECK_ENV = "FPIRHC_TEST_NO_DISK_CHECK"
"""Set (tests only): no disk-space check before a sweep, so that a test can fill a disk under a running job."""


def _disk_problem(sp, store: Path) -> str:
    """'' or why the sweep's runs not yet stored would not fit on the store's disk: the bytes estimated for its
    composed jobs (all, or the checked sample scaled to the sweep) that the store does not hold yet."""
    from .validate import disk_problem

    if not sp.sample or os.environ.get(NO_DISK_CHECK_ENV):
        return ""
    rows = Store(store).catalog().rows
    new = [(b, level) for rid, b, level, *_ in sp.sample if (rows.get(rid) or {}).get("status") not in ("ok", "diverged")]
    n_new = round(len(new) / len(sp.sample) * sp.count)
    if not n_new:
        return ""
    need = sum(b for b, _ in new) / len(new) * n_new
    return disk_problem(store, need, n_new, "record=" + "/".join(sorted({level for _, level in new})))


def _first_job(sp) -> Job:
    combo = next(sp.combos())
    spec = sp.composer(0, combo)
    return Job(0, spec.overrides, spec.config, spec.run_id, combo=combo, options=sp.composer.options(combo))


def _merge_store(argv: list[str]) -> list[str]:
    """The ``store=`` the command line (or its named sweep) sets, as an override list (for resolving it early)."""
    st = [a for a in argv if a.split("=", 1)[0] == "store"]
    return st[-1:] if st else []


def _first_specs(sp, store: Path):
    """The sweep's first jobs that the store does not hold, composed (for the early pool start); a job the store
    holds is found so by the light path (its id, no config built); a job that does not compose is skipped."""
    from .jobs import BULK_AGE

    st, code = Store(store), code_fingerprint()

    def complete(spec) -> bool:
        return not spec.force and st.is_complete(spec.run_id, code, spec.record, spec.record_every, max_age=BULK_AGE)

    for num, combo in enumerate(sp.combos()):
        if num >= _LOOK_AHEAD:
            return
        try:
            if sp.composer.light(num, combo, complete) is None:
                yield sp.composer(num, combo)
        except Exception:  # noqa: BLE001 - reported when the job runs
            continue

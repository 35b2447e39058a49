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
(:mod:`fpirhc.runs.index`) and exits 0 (every job ok, diverged or cached), 1 (a job failed or was lost) or
2 (bad input).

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

import contextlib
import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional

from . import hydra as _hydra
from .jobs import OUTCOME_FILE, JobSpec, job_key, run_job
from .prepare import PROG, Job, SweepError, _one_line, available_sweeps, load_sweep, prepare
from .store import Store, check_writable, code_fingerprint, git_commit, resolve_store

__all__ = ["main", "prepare", "run_job", "Job", "SweepError", "load_sweep", "available_sweeps"]

_PROGRESS_ENV = "FPIRHC_PROGRESS"
_PASSTHROUGH_FLAGS = ("-h", "--help", "--hydra-help", "--version", "--cfg", "-c", "--info", "-i",
                      "--shell-completion", "-sc", "--resolve", "--package", "-p", "--config-path", "-cp",
                      "--config-name", "-cn", "--config-dir", "-cd", "--experimental-rerun")
_STATUSES = ("ok", "cached", "diverged", "failed")
POOL_LAUNCHER = "parallel"
"""The ``hydra/launcher`` option of the pool launcher (the default in conf/config.yaml)."""


def _quote(v: str) -> str:
    return "'" + v.replace("\\", "\\\\").replace("'", "\\'") + "'"


def _arg(args: list[str], key: str) -> Optional[str]:
    v = next((a.split("=", 1)[1] for a in args if a.split("=", 1)[0] == key), None)
    return None if v is None else v.strip("'\"")


def _pool_settings(args: list[str]) -> Optional[dict]:
    """n_jobs and backend of the pool launcher if this sweep uses it, else None."""
    if (_arg(args, "hydra/launcher") or POOL_LAUNCHER) != POOL_LAUNCHER:
        return None
    import yaml

    conf = yaml.safe_load((_hydra.conf_dir() / "hydra" / "launcher" / f"{POOL_LAUNCHER}.yaml").read_text()) or {}
    n_jobs = _arg(args, "hydra.launcher.n_jobs")
    return {"n_jobs": int(n_jobs) if n_jobs is not None else int(conf.get("n_jobs", 2)),
            "backend": _arg(args, "hydra.launcher.backend") or conf.get("backend", "fork")}


def _start_pool_early(args: list[str], specs: list[JobSpec]):
    """If at least two jobs will be computed on a local pool of several workers, start it while Hydra sets up.

    The fork pool, once this machine's kernel cache is written (:func:`kernels_cached`): its workers are
    forked now and each loads the kernels, in parallel with the driver (0.5 s less on the main sweep than
    loading them here first). Otherwise the kernels are compiled or loaded here, once (:func:`warm_kernels`:
    workers started before the cache is written would each compile them), and a loky pool's workers start.
    """
    pool = _pool_settings(args)
    if pool is None or pool["n_jobs"] == 1 or (pool["backend"] == "dask" and _arg(args, "hydra.launcher.address")):
        return
    store, code, todo = Store(specs[0].store) if specs else None, code_fingerprint(), []
    for s in specs:
        if s.force or not store.is_complete(s.run_id, code):
            todo.append(s)
            if len(todo) == 2:
                if pool["backend"] == "fork" and kernels_cached():
                    from .launcher import fork_early
                    fork_early(pool["n_jobs"], todo[0].config)
                    return
                warm_kernels()
                if pool["backend"] == "loky":
                    from .launcher import warm_up
                    warm_up(pool["n_jobs"], todo[0].config)
                return


_WARM: dict = {}


def _warm_kernels() -> float:
    """:func:`fpirhc.method.warmup.warm_up`, imported when called (the driver loads numba only to warm up)."""
    from ..method.warmup import warm_up

    return warm_up()


_CACHED_MARK = "warmed-up"
"""A file in the kernel cache folder, written after a warm-up there succeeded (:func:`kernels_cached`)."""


def kernels_cached() -> bool:
    """True when this version's kernels are compiled on this machine (or are not compiled at all)."""
    from ..method._cache import CACHE_DIR

    return CACHE_DIR is None or (Path(CACHE_DIR) / _CACHED_MARK).is_file()


def warm_kernels() -> Optional[float]:
    """Compile (first time on a machine) or load the method's kernels in this process, once; seconds taken.

    Called before the workers start, so they load the on-disk cache instead of each compiling the same
    kernels (:mod:`fpirhc.method.warmup`); a failure only warns.
    """
    if "done" in _WARM:
        return _WARM.get("done")
    try:
        _WARM["done"] = secs = float(_warm_kernels())
    except Exception as e:  # noqa: BLE001 - a head start only; the jobs compile what they need
        _WARM["done"] = None
        print(f"[{PROG}] warning: kernel warm-up failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return None
    if secs > 0.05:
        print(f"[{PROG}] kernels compiled/loaded once before the workers start ({secs:.1f}s)", flush=True)
    from ..method._cache import CACHE_DIR

    if CACHE_DIR is not None:
        with contextlib.suppress(OSError):
            (Path(CACHE_DIR) / _CACHED_MARK).touch()
    return secs


def _collect(sweep_dir: Path, jobs: list[Job], found: dict):
    found = dict(found)
    if sweep_dir.is_dir():
        for p in sweep_dir.rglob(OUTCOME_FILE):
            try:
                d = json.loads(p.read_text())
                found.setdefault(int(d["num"]), d)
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
    task = hydra.main(config_path=str(_hydra.conf_dir()), config_name="config", version_base="1.3")(run_job)
    if any(a in ("-h", "--help") for a in argv):
        try:
            print(_hydra.help_text(*prepare([a for a in argv if a not in ("-h", "--help")])))
        except SweepError as e:
            print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr, flush=True)
            return 2
        return 0
    if any(a.split("=", 1)[0] in _PASSTHROUGH_FLAGS for a in argv):
        sys.argv = [PROG] + [a for a in argv if not a.startswith("sweep=")]
        task()
        return 0
    try:
        args, jobs = prepare(argv)
    except SweepError as e:
        print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    store = resolve_store(_arg(args, "store"))
    why = check_writable(store)
    if why:
        print(f"{PROG}: error: store={store} cannot be written: {why}", file=sys.stderr, flush=True)
        return 2
    args = [a for a in args if a.split("=", 1)[0] != "store"] + [f"store={_quote(str(store))}"]
    sweep_dir = next((a.split("=", 1)[1] for a in args if a.startswith("hydra.sweep.dir=")), None)
    if sweep_dir is None or "${" in sweep_dir:
        stamp = _dt.datetime.now().strftime("%Y-%m-%d/%H-%M-%S-%f")
        sweep_dir = str(Path("multirun", stamp).absolute())
        args = [a for a in args if not a.startswith("hydra.sweep.dir=")] + [f"hydra.sweep.dir={_quote(sweep_dir)}"]
    sweep_dir = Path(sweep_dir.strip("'\"")).absolute()
    commit = git_commit() or ""
    specs = {}
    for j in jobs:
        o = j.options
        progress = o.get("progress") if o.get("progress") is not None else len(jobs) == 1
        specs[job_key(j.num, j.combo)] = JobSpec(j.num, j.overrides, j.config, j.run_id, str(store),
                                                 bool(o.get("force")), progress, o.get("fail_at_horizon"),
                                                 git_commit=commit)
    saved = {k: os.environ.get(k) for k in ("FPIRHC_GIT_COMMIT", _PROGRESS_ENV)}
    saved_argv = sys.argv
    os.environ["FPIRHC_GIT_COMMIT"] = commit
    os.environ[_PROGRESS_ENV] = "1" if len(jobs) == 1 else "0"
    ids = {j.run_id for j in jobs}
    dup = f" ({len(jobs) - len(ids)} duplicate configs)" if len(ids) < len(jobs) else ""
    print(f"[{PROG}] {len(jobs)} job(s){dup} -> store {store}; Hydra logs {sweep_dir}", flush=True)
    t0 = time.time()
    hydra_code = 0
    with _launcher.prepared(specs) as outcomes:
        try:
            _start_pool_early(args, list(specs.values()))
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
        _collect(sweep_dir, jobs, outcomes)
    _compact(store)
    code = max(_summary(jobs, store, time.time() - t0), hydra_code)
    if cli:
        _launcher.shutdown()  # the process ends: stop the idle pool workers now rather than at exit
    return code



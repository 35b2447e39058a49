"""Hydra's submitit launchers packing ``chunk_size`` configs into one array task (for short jobs on Slurm).

A cluster schedules each array task on its own, and caps arrays at about 1,000 tasks: jobs of a second
or less are dominated by scheduling. ``hydra.launcher.chunk_size=K`` submits ceil(jobs / K) tasks, each
composing its K configs one after the other as the plain launcher does, then running fpirhc's jobs among
them as one chunk (their runs committed as batches, as a pool worker's are).
"""
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Sequence

from hydra.core.config_store import ConfigStore

try:
    from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf
    from hydra_plugins.hydra_submitit_launcher.submitit_launcher import LocalLauncher, SlurmLauncher
except ImportError:  # hydra-submitit-launcher not installed: nothing to extend
    LocalQueueConf = SlurmQueueConf = None

log = logging.getLogger(__name__)


if SlurmQueueConf is not None:
    class _Chunked:
        """Mixin over submitit's launchers: ``launch`` maps chunks of job parameters onto array tasks."""

        _EXECUTOR = "abstract"
        _BASE: Any = None  # the submitit launcher class (explicit: no zero-argument super() in plugin classes)

        def __init__(self, chunk_size: int = 1, **params: Any) -> None:
            self._BASE.__init__(self, **params)
            self.chunk_size = max(1, int(chunk_size))

        def run_chunk(self, chunk: List[tuple]) -> list:
            """One array task: each config composed and set up exactly as the plain launcher does; fpirhc's own
            task queues its job, and the task's jobs then run as one chunk whose runs are committed as batches
            (:func:`fpirhc.runs.task.deferred_jobs`); each JobReturn then carries its job's final status."""
            from fpirhc.runs.task import QUEUED, deferred_jobs

            with deferred_jobs() as done:
                returns = [self._one(k, *p) for k, p in enumerate(chunk)]
            for r in returns:
                if getattr(r, "_return_value", None) == QUEUED:  # its status (a search: its objective value)
                    from fpirhc.runs.tune import return_values

                    num = int(r.hydra_cfg.hydra.job.num)
                    r._return_value = return_values([done.get(num, {"num": num, "status": "lost"})])[0]
            return returns

        def _one(self, k: int, sweep_overrides, job_dir_key, job_num, job_id, singleton_state):
            """The plain launcher's ``__call__`` for the task's ``k``-th job, with its own ``hydra.job.id``
            (``<array task id>.<k>``: the task's id alone would be shared by all its jobs)."""
            import submitit
            from hydra.core.singleton import Singleton
            from hydra.core.utils import run_job, setup_globals
            from omegaconf import open_dict

            Singleton.set_state(singleton_state)
            setup_globals()
            sweep_config = self.hydra_context.config_loader.load_sweep_config(self.config, sweep_overrides)
            with open_dict(sweep_config.hydra.job) as job:
                job.id = f"{submitit.JobEnvironment().job_id}.{k}"
                sweep_config.hydra.job.num = job_num
            return run_job(hydra_context=self.hydra_context, task_function=self.task_function, config=sweep_config,
                           job_dir_key=job_dir_key, job_subdir_key="hydra.sweep.subdir")

        def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int):
            """Submit the jobs as submitit's launcher does (``chunk_size`` 1: each job its own array task running
            the plain launcher's ``__call__``; else ``chunk_size`` jobs per task), then wait for every task
            (:func:`_gather`; submitit's own launcher stopped at the first task that ended without results, and
            the driver reported the jobs still running as lost)."""
            import os

            import submitit
            from hydra.core.singleton import Singleton
            from hydra.core.utils import filter_overrides
            from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
            from omegaconf import OmegaConf

            params = dict(self.params)
            init_params = {"folder": params["submitit_folder"]}
            if "max_num_timeout" in params:
                init_params[f"{self._EXECUTOR}_max_num_timeout"] = params["max_num_timeout"]
            executor = submitit.AutoExecutor(cluster=self._EXECUTOR, **init_params)
            base = set(OmegaConf.structured(BaseQueueConf).keys())
            executor.update_parameters(**{k if k in base else f"{self._EXECUTOR}_{k}": v for k, v in params.items()
                                          if k not in ("submitit_folder", "max_num_timeout")})
            sweep_dir = Path(str(self.config.hydra.sweep.dir))
            sweep_dir.mkdir(parents=True, exist_ok=True)
            if "mode" in self.config.hydra.sweep:
                os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
            job_params = []
            for i, overrides in enumerate(job_overrides):
                idx = initial_job_idx + i
                log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
                job_params.append((list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state()))
            chunks = [job_params[i:i + self.chunk_size] for i in range(0, len(job_params), self.chunk_size)]
            since = time.time()
            if self.chunk_size == 1:
                log.info(f"Submitit '{self._EXECUTOR}' sweep output dir : {sweep_dir}")
                tasks = executor.map_array(self, *zip(*job_params))
            else:
                log.info(f"Submitit '{self._EXECUTOR}': {len(job_params)} jobs in {len(chunks)} array tasks "
                         f"(chunk_size={self.chunk_size}), sweep output dir {sweep_dir}")
                tasks = executor.map_array(_ChunkTask(self), chunks)
            stores: dict = {}  # one catalog per store for all the jobs of dead tasks (not on self: it is pickled)
            return _gather(tasks, chunks, sweep_dir, stored=lambda p, why: self._stored(p, why, since, stores))

        def _stored(self, p: tuple, why: str, since: float, stores: dict):
            """The outcome of job ``p`` of a task that ended without results, if the task had committed its run
            before it ended (a chunk commits every few seconds, its outcome files only at its end), else None.
            The job's run id is read from the config the task composed for it (``<job dir>/.hydra/config.yaml``;
            none: the job never started)."""
            from datetime import datetime, timezone

            from omegaconf import OmegaConf

            from fpirhc.runs import hydra as _hydra
            from fpirhc.runs.store import Store, run_id

            composed = Path(str(self.config.hydra.sweep.dir)) / str(p[2]) / ".hydra" / "config.yaml"
            if not composed.is_file():
                return None
            try:
                cfg = OmegaConf.load(composed)
                opts, rid = _hydra.runner_options(cfg), run_id(_hydra.job_config(cfg))
                store = stores.setdefault(str(opts["store"]), Store(str(opts["store"])))
                row = store.catalog(max_age=1.0).get(rid)
                if not row or row.get("status") not in ("ok", "diverged") or row.get("started") is None:
                    return None
                started = row["started"] if row["started"].tzinfo else row["started"].replace(tzinfo=timezone.utc)
                if started < datetime.fromtimestamp(since, timezone.utc):
                    return None  # stored before this sweep (the task would have called it cached, or recomputed it)
                full = store.run_row(rid) or {}
            except Exception as e:  # noqa: BLE001 - not an fpirhc job, an unreadable store: the job stays lost
                log.warning(f"job {p[2]}: its run not looked up in the store ({type(e).__name__}: {e})")
                return None
            return {"num": int(p[2]), "overrides": [o for o in p[0] if not o.startswith(("store=", "force="))],
                    "status": row["status"], "run_id": rid, "pid": full.get("pid"),
                    "rms_error": full.get("rms_error"), "wall_time": full.get("wall_time"),
                    "error": f"{why} ended without results after committing this run"}

    def _gather(tasks, chunks, sweep_dir: Path, stored=None) -> list:
        """Every task's JobReturns, waiting for each task in turn; a task that ended without results (cancelled,
        killed, out of time) gives its jobs FAILED returns carrying why, after the other tasks have been
        waited for (one dead task used to abort the wait: the others' jobs, still running, were called lost).
        ``stored(job params, why)``: the outcome of such a job whose run the task committed before it ended
        (written as the job's outcome file, so that the summary reports the run the store holds), or None."""
        from hydra.core.utils import JobReturn, JobStatus

        from fpirhc.runs.task import OUTCOME_FILE, write_outcome
        from fpirhc.runs.tune import return_values

        returns, dead = [], []
        for task, chunk in zip(tasks, chunks):
            try:
                _wait(task)
                r = task.results()[0]  # a chunk task's list of JobReturns, or the plain launcher's one
                returns.extend(r if isinstance(r, list) else [r])
            except Exception as e:  # noqa: BLE001 - submitit's UncompletedJobError, a failed job's exception
                why = " ".join(f"{type(e).__name__}: {e}".split())[:300]
                dead.append(task.job_id)
                err = RuntimeError(f"array task {task.job_id} ended without results: {why}")
                kept = 0
                for p in chunk:
                    job_dir = sweep_dir / str(p[2])
                    o = stored(p, f"array task {task.job_id}") if stored is not None and \
                        not (job_dir / OUTCOME_FILE).is_file() else None
                    if o is None:
                        returns.append(JobReturn(overrides=list(p[0]), status=JobStatus.FAILED, _return_value=err,
                                                 working_dir=str(job_dir)))
                        continue
                    kept += 1
                    write_outcome(job_dir, o)
                    returns.append(JobReturn(overrides=list(p[0]), status=JobStatus.COMPLETED,
                                             _return_value=return_values([o])[0], working_dir=str(job_dir)))
                log.error(f"array task {task.job_id} ended without results ({len(chunk)} jobs"
                          f"{f', {kept} of them committed before it ended' if kept else ''}): {why}")
        if dead:
            log.error(f"{len(dead)} of {len(tasks)} array tasks ended without results: {', '.join(dead)}")
        return returns

    def _wait(task, first: float = 0.02, most: float = 1.0) -> None:
        """Until submitit says ``task`` is done, checking after 20 ms, then twice as long each time up to 1 s.

        submitit's own wait (in ``results()``) sleeps a whole second between its checks, so each task's results
        came up to 1 s after it ended (a sweep of short local tasks waited more than it ran). ``done()`` is as
        cheap as submitit makes it: a file's existence, then the job's state (a local process's exit code; on
        Slurm, the watcher's sacct reading, which submitit throttles itself)."""
        done = getattr(task, "done", None)
        if done is None:
            return  # not a submitit job: its results() waits
        pause = first
        try:
            while not done():
                time.sleep(pause)
                pause = min(most, 2 * pause)
        except Exception:  # noqa: BLE001 - e.g. sacct unreachable: results() waits (and reports) as submitit does
            return

    class _ChunkTask:
        """The callable of one array task: ``run_chunk`` of the launcher, checkpointable as submitit's own tasks
        are (a task that times out or is preempted is requeued with the same chunk; its jobs already
        committed are then ``cached``)."""

        def __init__(self, launcher):
            self.launcher = launcher

        def __call__(self, chunk: List[tuple]) -> list:
            return self.launcher.run_chunk(chunk)

        def checkpoint(self, chunk: List[tuple]) -> Any:
            import submitit

            return submitit.helpers.DelayedSubmission(self, chunk)

    class LocalChunkedLauncher(_Chunked, LocalLauncher):
        _EXECUTOR = "local"
        _BASE = LocalLauncher

    class SlurmChunkedLauncher(_Chunked, SlurmLauncher):
        _EXECUTOR = "slurm"
        _BASE = SlurmLauncher

    @dataclass
    class LocalChunkedConf(LocalQueueConf):
        _target_: str = "hydra_plugins.fpirhc_launcher.chunked_submitit.LocalChunkedLauncher"
        chunk_size: int = 1

    @dataclass
    class SlurmChunkedConf(SlurmQueueConf):
        _target_: str = "hydra_plugins.fpirhc_launcher.chunked_submitit.SlurmChunkedLauncher"
        chunk_size: int = 1

    ConfigStore.instance().store(group="hydra/launcher", name="submitit_local_chunked", node=LocalChunkedConf,
                                 provider="fpirhc")
    ConfigStore.instance().store(group="hydra/launcher", name="submitit_slurm_chunked", node=SlurmChunkedConf,
                                 provider="fpirhc")

"""Hydra's submitit launchers packing ``chunk_size`` configs into one array task (for short jobs on Slurm).

A cluster schedules each array task on its own, and caps arrays at about 1,000 tasks: jobs of a second
or less are dominated by scheduling. ``hydra.launcher.chunk_size=K`` submits ceil(jobs / K) tasks, each
composing its K configs one after the other as the plain launcher does, then running fpirhc's jobs among
them as one chunk (their runs committed as batches, as a pool worker's are).
"""
import logging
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
            from fpirhc.runs.tune import return_values

            with deferred_jobs() as done:
                returns = [self._one(k, *p) for k, p in enumerate(chunk)]
            for r in returns:
                if getattr(r, "_return_value", None) == QUEUED:  # its status (a search: its objective value)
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
            if self.chunk_size == 1:
                return self._BASE.launch(self, job_overrides, initial_job_idx)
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
            job_params = []
            for i, overrides in enumerate(job_overrides):
                idx = initial_job_idx + i
                log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
                job_params.append((list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state()))
            chunks = [job_params[i:i + self.chunk_size] for i in range(0, len(job_params), self.chunk_size)]
            log.info(f"Submitit '{self._EXECUTOR}': {len(job_params)} jobs in {len(chunks)} array tasks "
                     f"(chunk_size={self.chunk_size}), sweep output dir {sweep_dir}")
            tasks = executor.map_array(_ChunkTask(self), chunks)
            return _gather(tasks, chunks, sweep_dir)

    def _gather(tasks, chunks, sweep_dir: Path) -> list:
        """Every task's JobReturns, waiting for each task in turn; a task that ended without results (cancelled,
        killed, out of time) gives its jobs FAILED returns carrying why, after the other tasks have been
        waited for (one dead task used to abort the wait: the others' jobs, still running, were called lost)."""
        from hydra.core.utils import JobReturn, JobStatus

        returns, dead = [], []
        for task, chunk in zip(tasks, chunks):
            try:
                returns.extend(task.results()[0])
            except Exception as e:  # noqa: BLE001 - submitit's UncompletedJobError, a failed job's exception
                why = " ".join(f"{type(e).__name__}: {e}".split())[:300]
                log.error(f"array task {task.job_id} ended without results ({len(chunk)} jobs): {why}")
                dead.append(task.job_id)
                err = RuntimeError(f"array task {task.job_id} ended without results: {why}")
                returns.extend(JobReturn(overrides=list(p[0]), status=JobStatus.FAILED, _return_value=err,
                                         working_dir=str(sweep_dir / str(p[2]))) for p in chunk)
        if dead:
            log.error(f"{len(dead)} of {len(tasks)} array tasks ended without results: {', '.join(dead)}")
        return returns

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

"""The pool launcher class; the work is in :mod:`fpirhc.runs.launcher` (imported when a sweep launches)."""
from typing import Any, Optional, Sequence

from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf


FPIRHC_TASKS = ("fpirhc.runs.task.run_job", "fpirhc.runs.tune.trial_task")
"""The Hydra tasks of ``python -m fpirhc.sweep`` (a grid; a search), the only ones this launcher serves."""


class PoolLauncher(Launcher):
    """Runs prepared fpirhc jobs on a persistent joblib pool (fpirhc's task only: another app's task is refused
    at setup, since the jobs are fpirhc configs, never calls of the task function).

    Keys (``hydra.launcher.<key>``): ``n_jobs`` (2; -1 = all cores), ``backend`` (fork, loky,
    threading, dask), ``address`` (dask scheduler; null = a LocalCluster of ``n_jobs`` workers),
    ``batch_size`` (joblib's; 1), ``progress`` (sweep progress bar; null = when the sweep has several jobs),
    ``job_timeout`` (seconds a job may run on the fork pool before its worker is killed and it is ``failed``;
    null = no limit).
    """

    def __init__(self, **params: Any) -> None:
        self.params = {k: (OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v)
                       for k, v in params.items()}
        unknown = sorted(set(self.params) - {"n_jobs", "backend", "address", "batch_size", "progress", "job_timeout"})
        if unknown:
            raise ValueError(f"hydra.launcher: unknown key(s) {', '.join(unknown)} for the fpirhc pool launcher; "
                             f"allowed: n_jobs, backend, address, batch_size, progress, job_timeout")
        self.config: Optional[DictConfig] = None
        self.task_function: Optional[TaskFunction] = None
        self.hydra_context: Optional[HydraContext] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        name = f"{getattr(task_function, '__module__', '?')}.{getattr(task_function, '__qualname__', '?')}"
        if name not in FPIRHC_TASKS:  # it runs fpirhc's prepared jobs, never the task it is given
            raise ValueError(f"hydra/launcher=parallel is fpirhc's pool launcher: it runs python -m fpirhc.sweep's "
                             f"own jobs, not the task {name}; choose another launcher (basic, joblib, "
                             f"submitit_local) for this app")
        self.config = config
        self.task_function = task_function
        self.hydra_context = hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from fpirhc.runs.launcher import launch

        return launch(self, job_overrides, initial_job_idx)

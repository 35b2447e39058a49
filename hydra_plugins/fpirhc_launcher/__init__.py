"""fpirhc's Hydra launchers (a ``hydra_plugins`` namespace package, found by Hydra's plugin discovery).

- :class:`~hydra_plugins.fpirhc_launcher.pool_launcher.PoolLauncher`: the default of ``python -m fpirhc.sweep``
  (``conf/hydra/launcher/parallel.yaml``): the configs the sweep driver composed and validated, on a
  persistent joblib pool (loky, or dask.distributed with ``backend=dask``), no ``.hydra`` per job.
- ``submitit_local_chunked`` / ``submitit_slurm_chunked`` (:mod:`.chunked_submitit`, used by
  ``conf/hydra/launcher/slurm.yaml``): Hydra's submitit launchers with ``chunk_size`` configs per array task.
- ``hydra/sweeper=fpirhc`` (:mod:`.prepared_sweeper`, the default in ``conf/config.yaml``): Hydra's basic
  sweeper, without composing again the jobs the sweep driver already composed.

Kept import-light: Hydra imports every module here each time it starts.
"""

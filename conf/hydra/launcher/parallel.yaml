# The default launcher: fpirhc's pool launcher (hydra_plugins/fpirhc_launcher). It runs the job configs
# the sweep driver already composed and validated on a persistent joblib pool, two at a time (the machine
# has 2 cores), with a sweep progress bar on stderr and no .hydra folder per job.
#   more workers:      hydra.launcher.n_jobs=4   (all cores: -1)
#   joblib's loky pool: hydra.launcher.backend=loky (fork, the default, forks the warmed-up driver)
#   a dask cluster:    hydra.launcher.backend=dask [hydra.launcher.address=tcp://HOST:8786]
#                      (no address: a LocalCluster of n_jobs workers; pip install 'fpirhc[dask]')
#   a wall-clock limit: hydra.launcher.job_timeout=600 (seconds a job may run on the fork pool; its worker is
#                      killed, the job stored as failed with the reason, the worker replaced)
#   Hydra's own joblib launcher, as before: hydra/launcher=joblib hydra.launcher.n_jobs=2
_target_: hydra_plugins.fpirhc_launcher.pool_launcher.PoolLauncher
n_jobs: 2
backend: fork
address: null
batch_size: 1
progress: null
job_timeout: null

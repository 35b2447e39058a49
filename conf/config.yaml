# Primary config of `python -m fpirhc.sweep` (MULTIRUN by default: no -m needed).
#
# Schema: fpirhc_schema (fpirhc/runs/hydra.py), generated from fpirhc.runs.config.SimulationConfig: every key
# of the simulation config, nullable, default null = "the scenario preset's value". A job runs
# fpirhc.runs.scenarios.scenario_config(scenario, **<the non-null keys>), so only what you set overrides
# the preset. `horizon` is deliberately absent: set it with +horizon=N (or ++horizon=N, or horizon=N).
#
#   python -m fpirhc.sweep +horizon=6,10,20
#   python -m fpirhc.sweep scenario=fig5 +horizon=6,10,20 optimizer.iterations=1,21,100 cost.alpha_c=6,8
#   python -m fpirhc.sweep sweep=paper T=0.5            # named sweeps: sweeps/*.yaml
#   python -m fpirhc.sweep store=/data/results force=true hydra/launcher=serial
defaults:
  - fpirhc_schema
  - scenario: fig9
  - plant: preset
  - cost: preset
  - optimizer: preset
  - tracking: preset
  - constraint: preset
  - override hydra/launcher: parallel
  # Hydra's basic sweeper without its second composition of the jobs fpirhc.sweep already composed
  - override hydra/sweeper: fpirhc
  - _self_

# Runner keys (not part of the run id):
#   store: result store folder; null = $FPIRHC_STORE or ./results (resolved at launch)
#   force: recompute runs that already have a complete ok result
#   progress: progress bar (null = only when the sweep has a single job)
#   fail_at_horizon: TEST ONLY - a job whose horizon equals this raises instead of simulating
force: false

hydra:
  mode: MULTIRUN
  job:
    chdir: false
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  help:
    app_name: fpirhc.sweep
    header: "fpirhc.sweep: run FPI-based adaptive RHC simulations as a Hydra multirun into a Parquet store"
    footer: |-
      Named sweeps: sweep=NAME (sweeps/NAME.yaml). Store layout and readers: fpirhc.store.
      Exit code: 0 all jobs ok/diverged/cached, 1 a job failed, 2 bad input (nothing started).
    template: |-
      ${hydra.help.header}

      python -m fpirhc.sweep [sweep=NAME] [store=PATH] [force=true] [key=value ...]

      Every key=value may be a comma list (a sweep axis). Examples:
        python -m fpirhc.sweep +horizon=6,10,20
        python -m fpirhc.sweep +horizon=6,10,20 optimizer.iterations=1,21,100 cost.alpha_c=6,8
        python -m fpirhc.sweep sweep=paper T=0.5
        python -m fpirhc.sweep hydra/launcher=serial          (one job at a time)
        python -m fpirhc.sweep hydra.launcher.backend=dask    (a dask.distributed cluster; sweeps/README.md)
        python -m fpirhc.sweep hydra/launcher=submitit_local  (submitit; hydra/launcher=slurm on a cluster)

      == Config groups ==
      $APP_CONFIG_GROUPS
      == Config (null = the scenario preset's value) ==
      $CONFIG

      ${hydra.help.footer}

# A SLURM cluster through submitit (pip install hydra-submitit-launcher; the store must be on a
# filesystem the compute nodes share):
#   python -m fpirhc.sweep hydra/launcher=slurm hydra.launcher.partition=NAME +horizon=6,10,20 store=/shared/results
# Short jobs: pack several configs into one array task (fewer, longer tasks; arrays are capped at ~1000):
#   python -m fpirhc.sweep hydra/launcher=slurm hydra.launcher.chunk_size=20 sweep=horizon_iterations ...
# Test the same path locally with hydra/launcher=submitit_local (or submitit_local_chunked).
defaults:
  - submitit_slurm_chunked

chunk_size: 1
timeout_min: 60
cpus_per_task: 1
tasks_per_node: 1
mem_gb: 2
nodes: 1

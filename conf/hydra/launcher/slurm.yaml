# A SLURM cluster through submitit (pip install hydra-submitit-launcher; the store must be on a
# filesystem the compute nodes share):
#   python -m fpirhc.sweep hydra/launcher=slurm hydra.launcher.partition=NAME +horizon=6,10,20 store=/shared/results
# Test the same path locally with hydra/launcher=submitit_local.
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 1
tasks_per_node: 1
mem_gb: 2
nodes: 1

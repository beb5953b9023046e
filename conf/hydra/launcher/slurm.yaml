# A SLURM cluster through Hydra's submitit launcher, one GPU a job (full Atari runs):
#   daqn-train -m hydra/launcher=slurm hydra.launcher.partition=gpu env=montezuma seed=0,1,2
# Each job writes its own run directory under hydra.sweep.dir and its own wandb run.
defaults:
  - submitit_slurm
  - _self_
timeout_min: 4320
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 64
nodes: 1
max_num_timeout: 3

# The submitit launcher on this machine (the SLURM path, without a cluster), to try a sweep:
#   daqn-train -m hydra/launcher=local_submitit seed=0,1
defaults:
  - submitit_local
  - _self_
timeout_min: 120
cpus_per_task: 1
gpus_per_node: 0

# Parallel local jobs through Hydra's joblib launcher, one process a job:
#   daqn-train -m hydra/launcher=local_parallel seed=0,1,2
# (plain `hydra/launcher=joblib` works too; this preset caps the jobs at the machine's cores.)
defaults:
  - joblib
  - _self_
n_jobs: 2
prefer: processes

# Parallel local jobs: daqn-train -m hydra/launcher=joblib_local seed=0,1
defaults:
  - joblib
  - _self_
n_jobs: 2

# DAQN with the paper's constants (m = N_explore = 100, step cap 500 in env.step_cap).
defaults:
  - daqn_schema
  - _self_
name: daqn
l0: dqn

defaults:
  - grid_schema
  - _self_
name: toy_mr
obs_mode: grid
# The paper's Toy MR has no step limit (env.max_steps=null). 10,000 is kept because the baselines'
# Monte-Carlo return (and their replay commit) waits for the episode's end; DAQN's options are
# capped at 500 steps and do not need it.
max_steps: 10000

defaults:
  - grid_schema
  - _self_
name: toy_mr
obs_mode: grid
max_steps: 10000

defaults:
  - grid_schema
  - _self_
name: four_rooms
obs_mode: grid
max_steps: 10000

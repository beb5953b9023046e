# DAQN, the project's recipe: the paper's planner, the L0 constants that made the grid worlds'
# heads learn (benchmarks/l0_target.py, docs/results.md), and sizes per domain.
# Settings that differ between domains are looked up by env.name, not by a file's name (a user's
# own env YAML with `name: toy_mr` gets Toy MR's): ${per_env:NAME, {env: value, ...}, otherwise}.
# `agent=daqn_paper` runs the paper's constants.
defaults:
  - daqn_schema
  - _self_
name: daqn
l0: dqn
planner:
  m: "${per_env:${env.name}, {four_rooms: 20}, 100}"          # tries before an option is known (paper: 100)
  n_explore: "${per_env:${env.name}, {four_rooms: 50}, 100}"  # explore runs per state (paper: 100)
network:
  # not a paper constant but a size: Atari expects "hundreds or thousands" of L0 AMDPs
  head_capacity: "${per_env:${env.name}, {montezuma: 2000, venture: 2000}, 300}"
replay:
  capacity: "${per_env:${env.name}, {four_rooms: 200000}, 1000000}"
optim:
  # Adam fits the small grid network's Q-values far better than DQN's RMSProp there
  name: "${per_env:${env.name}, {four_rooms: adam, toy_mr: adam}, rmsprop}"
  lr: "${per_env:${env.name}, {four_rooms: 1.0e-3, toy_mr: 1.0e-3}, 2.5e-4}"
learner:
  learning_starts: "${per_env:${env.name}, {four_rooms: 2000, toy_mr: 2000}, 5000}"
  target_update_every: "${per_env:${env.name}, {four_rooms: 400, toy_mr: 400}, 30000}"
  action_gap: "${per_env:${env.name}, {four_rooms: 0.5, toy_mr: 0.5}, 0.0}"

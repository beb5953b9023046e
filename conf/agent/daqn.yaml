# DAQN, the project's recipe: the paper's planner with shared explore budgets and weak-option
# retries, an L0 whose heads learn from relabelled and successful runs and start from their
# sibling's weights, the L0 constants that made the grid worlds' heads learn
# (benchmarks/l0_target.py), an L0 that does not loop on the grid worlds, and sizes per domain.
# Together they are the best recipe measured (docs/results.md: Four Rooms 1.0 at 100k on 3/3
# seeds, Toy MR 24 rooms); the ablation there (`python -m benchmarks.sample_efficiency ablation`)
# leaves out each of them.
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
  explore_scope: local  # states an explore run cannot tell apart share their explore runs
  # on Toy MR the planner walks predicted states (a known option's outcome in a key configuration
  # not walked yet) with each state's own outcome statistics: the oracle L0 finds the 24 rooms in
  # 0.80M-1.16M frames against 1.22M-2.05M (docs/results.md,
  # "The planner of `agent=daqn`, measured with perfect skills")
  unseen_states: "${per_env:${env.name}, {toy_mr: predicted}, stay}"
  outcomes: "${per_env:${env.name}, {toy_mr: per_state}, pooled}"
  # evaluation runs plan over every option tried, as the original implementation evaluates, not
  # only over those with m tries: with perfect skills the first evaluation >= 0.95 came 11k frames
  # after the last room instead of 111k (the goal's option needs m runs that end the episode)
  eval_options: "${per_env:${env.name}, {toy_mr: tried}, known}"
  # on Toy MR a change of the keys held is an amount ("open the door" learnt holding one key
  # applies holding two) and explore budgets see keys held as none or some: noisy-skills testbed
  # 24 rooms at 1.13M-1.28M on seeds 0-2 against 2.13M / 2.19M / missed; the learned L0 24 rooms
  # at 1.835M (seed 1) and, in its first version, 1.95M (seed 0), evaluation 1.0 at 2.0M on both
  # (docs/results.md, Toy MR)
  option_diffs: "${per_env:${env.name}, {toy_mr: counted}, absolute}"
  m_weak: 300           # an option failing its evaluation runs keeps its R-Max value for 300 tries
  weak_options: retry   # and, still weak, 100 more after a rest of 20k option runs (doubling)
network:
  # not a paper constant but a size: Atari expects "hundreds or thousands" of L0 AMDPs
  head_capacity: "${per_env:${env.name}, {montezuma: 2000, venture: 2000}, 300}"
  head_init: sibling    # a new option's head starts as the trained head of the same move elsewhere
relabel_fraction: 0.5   # half of each batch replayed for another option of the same abstract state
success_fraction: 0.25  # a quarter of each batch from runs that reached a known option's goal
# the grid worlds' L0 takes the best of the actions tried least often from its cell in the option
# run: no greedy loop (a wall bump, two cells pointing at each other), the cause of the evaluation
# dips (daqn/envs/repeat_guard.py); Atari keeps epsilon-greedy (not measured there)
acting: "${per_env:${env.name}, {four_rooms: no_repeat, toy_mr: no_repeat}, epsilon_greedy}"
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

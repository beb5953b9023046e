# @package _global_
# Picked automatically for env=four_rooms agent=daqn (the default job), sized for 2 CPU cores.
# Without it (`daqn-train ~tuning`): the paper's m = N_explore = 100 and DQN's L0 constants
# (Mnih et al. 2015: RMSProp lr 2.5e-4, a target copy every 30k steps, replay 1M).
agent:
  planner:
    m: 20          # tries before an option is known (paper: 100)
    n_explore: 50  # executions before a state's explore option retires (paper: 100)
  optim:
    name: adam     # fits the small grid network's Q-values far better than DQN's RMSProp here
    lr: 1.0e-3
  learner:
    learning_starts: 2000
    target_update_every: 400
    action_gap: 0.5
  replay:
    capacity: 200000

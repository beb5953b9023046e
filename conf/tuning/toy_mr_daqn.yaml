# @package _global_
# Picked automatically for env=toy_mr agent=daqn. The planner keeps the paper's m = N_explore = 100
# (the Toy MR sectors are drawn so that 100 random explore runs find every step of the solution,
# docs/maps.md); the L0 learner takes the recipe that made Four Rooms' heads learn
# (benchmarks/l0_target.py, docs/results.md): Adam 1e-3, a target copy every 400 frames and
# advantage learning alpha 0.5. `daqn-train env=toy_mr ~tuning` runs the paper's constants.
agent:
  optim:
    name: adam
    lr: 1.0e-3
  learner:
    learning_starts: 2000
    target_update_every: 400
    action_gap: 0.5

# DAQN with the paper's constants: m = N_explore = 100, DQN's L0 (RMSProp 2.5e-4, a target copy
# every 30k steps, learning from 5k transitions, replay 1M), MMC beta 0.1; the step cap is
# env.step_cap (500). Only the number of L0 heads, a size and not a constant, follows the domain.
defaults:
  - daqn_schema
  - _self_
name: daqn_paper
l0: dqn
network:
  head_capacity: "${per_env:${env.name}, {montezuma: 2000, venture: 2000}, 300}"

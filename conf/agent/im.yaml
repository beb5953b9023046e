# Double DQN + MMC with the pseudo-count exploration bonus (Bellemare et al. 2016).
defaults:
  - baseline_schema
  - _self_
_target_: daqn.agents.baselines.DDQNAgent
name: im
intrinsic_beta: 0.05

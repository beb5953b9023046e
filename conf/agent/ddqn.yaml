# Double DQN with the Mixed Monte-Carlo return on the environment reward.
defaults:
  - baseline_schema
  - _self_
_target_: daqn.agents.baselines.DDQNAgent
name: ddqn

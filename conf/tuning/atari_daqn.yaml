# @package _global_
# Shared by montezuma_daqn.yaml and venture_daqn.yaml. Not a paper constant but a size: the paper expects
# "hundreds or thousands" of L0 AMDPs on Atari, so a 50M-frame run should not start with the grid
# worlds' 300 (a run that outgrows it stops with an error and resumes with a larger value). 2,000
# heads of 18 actions on 512 features are 18M parameters (74 MB); updates step only the heads in use.
agent:
  network:
    head_capacity: 2000

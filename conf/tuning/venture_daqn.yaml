# @package _global_
# Picked automatically for env=venture agent=daqn: the Atari L0 head capacity (atari_daqn.yaml).
defaults:
  - atari_daqn

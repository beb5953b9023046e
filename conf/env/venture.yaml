defaults:
  - atari_schema
  - _self_
name: venture

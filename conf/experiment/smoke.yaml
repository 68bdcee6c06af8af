# @package _global_
# The tiniest preset, for tests and smoke runs: a few small synthetic frames, a coarse grid, the smoke model size
# (conf/size/smoke.yaml) and schedule (conf/schedule/smoke.yaml).
defaults:
  - override /grid: vod
  - override /size: smoke
  - override /schedule: smoke
dataset:
  image_scale: 0.125           # 1936x1216 -> 242x152
grid:
  pillar_size: [0.64, 0.64]   # 80 x 80 pillars -> 40 x 40 BEV of 1.28 m
  z_bins: 5
  depth_bins: 30

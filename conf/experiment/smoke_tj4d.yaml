# @package _global_
# The smoke preset on TJ4DRadSet (the synthetic layout by default): the smoke model size and schedule on the TJ4D
# range, images shrunk to 240x180, 0.32 m pillars (216 x 248 pillars: a multiple of the radar backbone's stride 8).
defaults:
  - override /grid: tj4d
  - override /dataset: tj4d_synth
  - override /size: smoke
  - override /schedule: smoke
dataset:
  image_scale: 0.1875          # 1280x960 -> 240x180
grid:
  pillar_size: [0.32, 0.32]

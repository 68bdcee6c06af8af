# @package _global_
# The tiniest preset, for tests and smoke runs: a few small synthetic frames, a coarse grid, minimal widths.
defaults:
  - override /grid: vod
dataset:
  image_scale: 0.125           # 1936x1216 -> 242x152
grid:
  pillar_size: [0.64, 0.64]   # 80 x 80 pillars -> 40 x 40 BEV of 1.28 m
  z_bins: 5
  depth_bins: 30
radar:
  pillar:
    max_points_per_pillar: 8
    max_pillars: [1500, 3000]
    feat_channels: [16]
  second:
    out_channels: [16, 32, 32]
    layer_nums: [1, 1, 1]
  fpn:
    out_channels: [16, 16, 16]
image:
  deepen_factor: 0.33
  widen_factor: 0.125
  neck_channels: 16
  channels: 16
fusion:
  out_channels: 32
  num_convs: 1
head:
  share_conv_channel: 16
  head_conv: 16
  min_radius: 1
trainer:
  epochs: 2
  batch_size: 2
  num_workers: 0
  log_every: 1
  checkpoint_every: 1
  progress: false
  visualise_frames: 1
optim:
  scheduler:
    milestones: [1]

# @package _global_
# CPU preset: the VoD synthetic data shrunk to 484x304 at load time, 0.32 m pillars (160x160 -> 80x80 BEV of 0.64 m), narrow
# channels and fewer pillars, trained on the CPU schedule (conf/schedule/cpu.yaml). Same code paths as the paper
# preset; combines with view_transform=<name>.
defaults:
  - override /grid: vod
  - override /schedule: cpu
dataset:
  image_scale: 0.25            # 1936x1216 -> 484x304
grid:
  pillar_size: [0.32, 0.32]
radar:
  pillar:
    max_pillars: [4000, 8000]
    feat_channels: [32]
  second:
    out_channels: [32, 64, 128]
    layer_nums: [2, 3, 3]
  fpn:
    out_channels: [32, 32, 32]
image:
  widen_factor: 0.125
  neck_channels: 32
  channels: 32
fusion:
  out_channels: 64
head:
  share_conv_channel: 32
  head_conv: 32

# @package _global_
# CPU preset on TJ4DRadSet (the synthetic layout by default): the widths of experiment/small.yaml on the TJ4D range,
# images shrunk to 480x360 at load time, 0.32 m pillars (432 x 496 -> 216 x 248 pillars, 108 x 124 BEV), trained on
# the CPU schedule (conf/schedule/cpu.yaml).
defaults:
  - override /grid: tj4d
  - override /dataset: tj4d_synth
  - override /schedule: cpu
dataset:
  image_scale: 0.375           # 1280x960 -> 480x360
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

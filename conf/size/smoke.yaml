# @package _global_
# The tiniest model of the smoke presets (experiment/smoke*.yaml, for tests): minimal widths and depths.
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

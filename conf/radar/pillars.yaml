# PointPillars encoder + SECOND + SECONDFPN (LXL_vod.py). The keys are lxl.radar.RadarBranch's arguments: pillar ->
# PillarEncoder, second -> SECOND, fpn -> SECONDFPN (the channel widths between them are wired by RadarBranch).
defaults:
  - radar_schema
  - _self_

pillar:
  max_points_per_pillar: 10
  max_pillars: [16000, 40000]   # (train, test)
  feat_channels: [64]           # PFN widths
second:
  out_channels: [64, 128, 256]
  layer_nums: [3, 5, 5]
  layer_strides: [2, 2, 2]
fpn:
  out_channels: [128, 128, 128]   # concatenated: C_P = 384
  upsample_strides: [1, 2, 4]

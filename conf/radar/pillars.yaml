# PointPillars encoder + SECOND + SECONDFPN (LXL_vod.py).
max_points_per_pillar: 10
max_pillars: [16000, 40000]   # (train, test)
pfn_channels: [64]
second_channels: [64, 128, 256]
second_layers: [3, 5, 5]
second_strides: [2, 2, 2]
fpn_channels: [128, 128, 128]   # concatenated: C_P = 384
fpn_strides: [1, 2, 4]

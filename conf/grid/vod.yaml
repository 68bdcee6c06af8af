# The only place the VoD ranges appear (LXL_vod.py / paper "Hyper-parameter Settings").
defaults:
  - grid_schema
  - _self_
pcr: [0.0, -25.6, -3.0, 51.2, 25.6, 2.0]
pillar_size: [0.16, 0.16]   # 320 x 320 pillars
bev_stride: 2               # SECOND + FPN at stride 2 -> 160 x 160 BEV of 0.32 m
z_bins: 5                   # image voxels and radar occupancy: 5 bins of 1 m over [-3, 2]
depth_bins: 60              # 60 bins of 1 m over [0, 60)
max_depth: 60.0

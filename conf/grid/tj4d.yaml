# TJ4DRadSet range from the paper; "the other hyper-parameters remain consistent with VoD".
# Deviation (documented): the depth range grows to 70 m (70 bins of 1 m) so that image features can reach the
# far end of the 69.12 m range; with VoD's 60 m every voxel beyond 60 m would be masked out.
defaults:
  - grid_schema
  - _self_
pcr: [0.0, -39.68, -4.0, 69.12, 39.68, 2.0]
pillar_size: [0.16, 0.16]   # 432 x 496 pillars
bev_stride: 2               # 216 x 248 BEV
z_bins: 5
depth_bins: 70
max_depth: 70.0

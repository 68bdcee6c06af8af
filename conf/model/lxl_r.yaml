# LXL-R: the radar branch and the head alone (no image branch, occupancy net or fusion).
defaults:
  - model_schema
  - _self_
name: lxl_r
modalities: [radar]
bev_flip_prob: 0.5
point_flip_prob: 0.5
compress_kernel: 3     # first conv of the height compression of every lift (LXL: 3x3)

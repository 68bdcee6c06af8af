# LXL: radar + camera.
defaults:
  - model_schema
  - _self_
name: lxl
modalities: [radar, camera]
bev_flip_prob: 0.5     # LXL's bev_augmentation_rate: independent flip of both BEV maps and the GT
point_flip_prob: 0.5   # RandomFlip3D of points and GT (calibration flipped with them)
compress_kernel: 3     # first conv of the height compression of every lift (LXL: 3x3)

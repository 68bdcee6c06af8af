# Real TJ4DRadSet: set dataset.root=/path/to/TJ4DRadSet_4DRadar (images are distributed separately;
# dataset.images=false for radar-only LXL-R). Image size assumed 1280x960 (not stated by the dataset).
defaults:
  - dataset_schema
  - base/common
  - _self_

kind: tj4d
synth: null
root: ???
image_size: [1280, 960]
radar: velodyne
classes: [Car, Pedestrian, Cyclist, Truck]
# The TJ4DRadSet mmdet3d loader uses [0, 1, 2, 3, 5]: x, y, z, V_r, Power.
features: [x, y, z, v_r, power]
val_split: test

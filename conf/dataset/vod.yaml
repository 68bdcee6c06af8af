# Real View-of-Delft: set dataset.root=/path/to/view_of_delft_PUBLIC.
defaults:
  - dataset_schema
  - base/common
  - _self_

kind: vod
synth: null
root: ???
image_size: [1936, 1216]   # (W, H) on disk
radar: radar_5frames
classes: [Car, Pedestrian, Cyclist]
features: [x, y, z, rcs, v_r, v_r_comp, time]
val_split: val

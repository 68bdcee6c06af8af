# Real View-of-Delft: set dataset.root=/path/to/view_of_delft_PUBLIC.
kind: vod
synth: null
root: ???
image_size: [1936, 1216]
image_scale: 1.0
radar: radar_5frames
classes: [Car, Pedestrian, Cyclist]
features: [x, y, z, rcs, v_r, v_r_comp, time]
image_mean: [147.666, 135.721, 106.998]
image_std: [71.947, 71.020, 66.431]
train_split: train
val_split: val
images: true

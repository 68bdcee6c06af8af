# Real TJ4DRadSet: set dataset.root=/path/to/TJ4DRadSet_4DRadar (images are distributed separately;
# dataset.images=false for radar-only LXL-R). Image size assumed 1280x960 (not stated by the dataset).
kind: tj4d
synth: null
root: ???
image_size: [1280, 960]
image_scale: 1.0
radar: velodyne
classes: [Car, Pedestrian, Cyclist, Truck]
features: [x, y, z, v_r, power]
image_mean: [147.666, 135.721, 106.998]
image_std: [71.947, 71.020, 66.431]
train_split: train
val_split: test
images: true

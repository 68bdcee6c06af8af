# Synthetic data in the TJ4DRadSet layout (Car, Pedestrian, Cyclist, Truck up to 70 m).
kind: tj4d
synth:
  frames: 300
  seed: 0
  image_size: [1280, 960]
root: ${paths.data_dir}/synth_tj4d_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_s${dataset.synth.seed}
image_size: ${dataset.synth.image_size}
image_scale: 1.0
radar: velodyne
classes: [Car, Pedestrian, Cyclist, Truck]
# The TJ4DRadSet mmdet3d loader uses [0, 1, 2, 3, 5]: x, y, z, V_r, Power.
features: [x, y, z, v_r, power]
image_mean: [147.666, 135.721, 106.998]
image_std: [71.947, 71.020, 66.431]
train_split: train
val_split: val
images: true

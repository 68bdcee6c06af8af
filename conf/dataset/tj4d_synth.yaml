# Synthetic data in the TJ4DRadSet layout (Car, Pedestrian, Cyclist, Truck up to 70 m): conf/dataset/tj4d.yaml plus
# what is synthetic (the generator writes a val split, the real dataset evaluates on test). The world's knobs are in
# dataset/base/synth.yaml.
defaults:
  - tj4d
  - base/synth
  - _self_

synth:
  frames: 300
  seed: 0
  max_range: 70.0           # m: objects are placed and annotated within this range of the radar (TJ4DRadSet's)
  image_size: [1280, 960]
root: ${paths.data_dir}/synth_tj4d_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_s${dataset.synth.seed}
image_size: ${dataset.synth.image_size}
val_split: val

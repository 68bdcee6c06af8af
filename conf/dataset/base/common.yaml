# @package dataset
# What every dataset of conf/dataset/ shares (each extends this file; not an option of its own).
image_scale: 1.0                          # resize factor applied when loading (intrinsics scaled)
# BGR image statistics (LXL's VoD-train values; paper "Training Details"), also used for TJ4DRadSet.
image_mean: [147.666, 135.721, 106.998]
image_std: [71.947, 71.020, 66.431]
train_split: train
images: true
depth_maps: false                         # Sample.depth_map from depth_2/ (synthetic datasets only; real ones have none)

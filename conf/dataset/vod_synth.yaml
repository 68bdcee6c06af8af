# The embedded default: the synthetic generator's VoD-layout output, read by the real VoD reader.
# It is generated on first use (lxl-data synth) if the folder does not exist yet. Images are written at the
# real camera size so that the label files' 2-D boxes (and the official 40 px height rule) mean what they mean
# on real VoD; CPU presets shrink them at load time with image_scale (intrinsics scaled with them).
kind: vod
synth:
  frames: 300
  seed: 0
  image_size: [1936, 1216]
root: ${paths.data_dir}/synth_vod_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_s${dataset.synth.seed}
image_size: ${dataset.synth.image_size}   # (W, H) on disk
image_scale: 1.0                          # resize factor applied when loading (intrinsics scaled)
radar: radar_5frames
classes: [Car, Pedestrian, Cyclist]
features: [x, y, z, rcs, v_r, v_r_comp, time]
# BGR image statistics (LXL's VoD-train values; paper "Training Details").
image_mean: [147.666, 135.721, 106.998]
image_std: [71.947, 71.020, 66.431]
train_split: train
val_split: val
images: true

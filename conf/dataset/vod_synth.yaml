# The embedded default: the synthetic generator's VoD-layout output, read by the real VoD reader (conf/dataset/vod.yaml
# plus what is synthetic). It is generated on first use (lxl-data synth) if the folder does not exist yet. Images are
# written at the real camera size so that the label files' 2-D boxes (and the official 40 px height rule) mean what
# they mean on real VoD; CPU presets shrink them at load time with image_scale (intrinsics scaled with them). The
# world's knobs are in dataset/base/synth.yaml.
defaults:
  - vod
  - base/synth
  - _self_

synth:
  frames: 300
  seed: 0
  max_range: 50.0           # m: objects are placed and annotated within this range of the radar (VoD's)
  image_size: [1936, 1216]
root: ${paths.data_dir}/synth_vod_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_s${dataset.synth.seed}
image_size: ${dataset.synth.image_size}

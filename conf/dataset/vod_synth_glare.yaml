# The synthetic VoD-layout world (vod_synth) with low-sun glare in its over-exposed ("shiny") frames: the dataset of
# the illumination-gate study (docs/deployment.md §3; sweeps/gate.yaml). Its own folder, since the glare changes the
# images of those frames. The image encoder is pretrained in the same world (another seed), also in a folder of its
# own: conf/pretrain.yaml's root carries the glare.
defaults:
  - vod_synth
  - _self_

synth:
  glare: 1.0
root: ${paths.data_dir}/synth_vod_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_glare${dataset.synth.glare}_s${dataset.synth.seed}

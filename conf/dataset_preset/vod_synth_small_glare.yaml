# @package dataset
# The small preset's world (vod_synth_small) with low-sun glare in its over-exposed ("shiny") frames: the dataset of
# the illumination-gate study (docs/deployment.md; sweeps/gate.yaml). Its own folder (the glare changes the images of
# those frames); the image encoder is pretrained in the same world, another seed, in a folder of its own too
# (conf/pretrain.yaml's root carries the glare).
defaults:
  - vod_synth_small
synth:
  glare: 1.0
root: ${paths.data_dir}/synth_vod_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_${dataset.synth.max_range}m_glare${dataset.synth.glare}_s${dataset.synth.seed}

# @package dataset
# The small preset on the glare world: vod_synth_small's frames, split and 24 m world, in the glare world's folder.
defaults:
  - vod_synth_small
root: ${paths.data_dir}/synth_vod_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_${dataset.synth.max_range}m_glare${dataset.synth.glare}_s${dataset.synth.seed}

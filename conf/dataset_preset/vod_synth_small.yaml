# @package dataset
# The small preset (the main job) on the synthetic VoD layout: 600 frames in 60 clips, half of the clips for
# validation (300 frames, enough for the report's intervals; 300 training frames, what 450 steps of batch 2 use),
# in a world annotated within 24 m of the radar (experiment/small.yaml's point-cloud range: 25.6 m ahead, +-12.8 m
# to the sides; VoD's own is 50 m) with as many objects per clip as the 50 m world: the CPU budget's cut
# (docs/main_job.md).
synth:
  frames: 600
  val_fraction: 0.5
  max_range: 24.0
root: ${paths.data_dir}/synth_vod_${dataset.synth.frames}f_${dataset.synth.image_size.0}x${dataset.synth.image_size.1}_${dataset.synth.max_range}m_s${dataset.synth.seed}

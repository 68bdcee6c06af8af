# @package dataset
# The small preset (the main job) on the synthetic VoD layout: 600 frames in 60 clips, half of the clips for
# validation (300 frames, enough for the report's intervals; 300 training frames, what 450 steps of batch 2 use).
synth:
  frames: 600
  val_fraction: 0.5

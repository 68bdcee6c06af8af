# @package dataset
# The smoke preset on the synthetic VoD layout: a few frames (real datasets are left as they are).
synth:
  frames: 12
  sequence_frames: 1   # one frame per clip: the split and the per-frame lighting tests of the smoke runs stay frame-level

# @package dataset
# The smoke preset on the synthetic TJ4DRadSet layout: a few frames.
synth:
  frames: 12
  sequence_frames: 1   # one frame per clip: the split and the per-frame lighting tests of the smoke runs stay frame-level

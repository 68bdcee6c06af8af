# @package dataset
# The smoke preset on the synthetic VoD layout: a few frames (real datasets are left as they are).
synth:
  frames: 12

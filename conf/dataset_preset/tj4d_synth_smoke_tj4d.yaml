# @package dataset
# The smoke preset on the synthetic TJ4DRadSet layout: a few frames.
synth:
  frames: 12

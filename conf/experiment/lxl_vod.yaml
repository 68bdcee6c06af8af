# @package _global_
# LXL on VoD at paper fidelity: full-size 1936x1216 image (padded to 1952x1216, no resize), C_I = C_P = 384,
# Z = 5, 160x160 BEV, D = 60. With the default synthetic data the images are generated at full size; for the
# real dataset add `dataset=vod dataset.root=/path/to/view_of_delft_PUBLIC`.
defaults:
  - override /grid: vod
  - override /model: lxl
dataset:
  synth:
    image_size: [1936, 1216]

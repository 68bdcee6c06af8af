# @package _global_
# LXL on VoD at paper fidelity: full-size 1936x1216 image (padded to 1952x1216, no resize), C_I = C_P = 384,
# Z = 5, 160x160 BEV, D = 60 (the defaults of the config groups). For the real dataset add
# `dataset=vod dataset.root=/path/to/view_of_delft_PUBLIC`.
defaults:
  - override /grid: vod
  - override /model: lxl

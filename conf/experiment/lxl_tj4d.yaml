# @package _global_
# LXL on TJ4DRadSet (4 classes, its range). Real data: `dataset=tj4d dataset.root=/path/to/TJ4DRadSet_4DRadar`.
defaults:
  - override /grid: tj4d
  - override /dataset: tj4d_synth
  - override /model: lxl

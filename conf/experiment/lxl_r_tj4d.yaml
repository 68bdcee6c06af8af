# @package _global_
# LXL-R (radar only) on TJ4DRadSet.
defaults:
  - override /grid: tj4d
  - override /dataset: tj4d_synth
  - override /model: lxl_r

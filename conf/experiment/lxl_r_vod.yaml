# @package _global_
# LXL-R (radar only) on VoD.
defaults:
  - override /grid: vod
  - override /model: lxl_r

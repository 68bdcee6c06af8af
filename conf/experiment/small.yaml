# @package _global_
# CPU preset: the VoD synthetic data shrunk to 484x304 at load time, 0.32 m pillars (160x160 -> 80x80 BEV of
# 0.64 m), the small model size (conf/size/small.yaml: narrow channels, fewer pillars), trained on the CPU schedule
# (conf/schedule/cpu.yaml). Same code paths as the paper preset; combines with view_transform=<name>.
defaults:
  - override /grid: vod
  - override /size: small
  - override /schedule: cpu
dataset:
  image_scale: 0.25            # 1936x1216 -> 484x304
grid:
  pillar_size: [0.32, 0.32]

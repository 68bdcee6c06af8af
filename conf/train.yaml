# lxl-train / lxl.api.compose entry config. Config groups mirror the code folders; experiment/ holds deltas.
defaults:
  - grid: vod
  - dataset: vod_synth
  - model: lxl
  - radar: pillars
  - image: yolox_s
  - view_transform: lxl_occupancy
  - fusion: concat
  - head: centerpoint
  - experiment: null
  - optional local: default
  - _self_

seed: 0
paths:
  data_dir: data
  output_dir: outputs/${now:%Y-%m-%d_%H-%M-%S}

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
  - optim: adamw_step
  - trainer: default
  - tracking: mlflow
  - experiment: null
  - optional dataset_preset: ${dataset}_${experiment}
  - optional local: default
  - _self_

seed: 0
resume: false      # continue from the latest checkpoint under paths.output_dir
run_name: null     # default: <experiment>-<view_transform>-s<seed>
paths:
  data_dir: data                                   # synthetic datasets are generated here
  output_dir: outputs/${lxl.run_id:}               # everything a command writes (runs, checkpoints, MLflow)
  cache_dir: null                                  # feature statistics (default $LXL_CACHE_DIR or ~/.cache/lxl)

hydra:
  run:
    dir: ${paths.output_dir}
  sweep:
    dir: ${paths.output_dir}
    subdir: ${hydra.job.num}
  job:
    chdir: false

# lxl-train / lxl.api.compose entry config. Config groups mirror the code folders; experiment/ holds deltas.
# train_schema (lxl/harness/schema.py) types every key: a misspelt or unknown key fails when the config is composed.
defaults:
  - train_schema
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
  - size: null         # a model size over radar/image/fusion/head (size/small.yaml, size/smoke.yaml)
  - schedule: null     # a training schedule over trainer/optim (schedule/cpu.yaml: the small presets' CPU schedule)
  - experiment: null
  - assist: null       # the radar assistance of a lift that offers one (assist/<name>.yaml sets view_transform.assist)
  - optional dataset_preset: ${dataset}_${experiment}
  - optional local: default   # conf/local/default.yaml: machine-local settings (# @package _global_)
  - _self_

seed: 0
resume: false      # continue from the latest checkpoint under paths.output_dir
run_name: null     # default: <experiment>-<view_transform>-s<seed>
paths:
  data_dir: data                                   # synthetic datasets are generated here
  root: outputs                                    # default home of runs and of the one MLflow store
  output_dir: ${paths.root}/${lxl.run_id:}         # this run's folder (new or empty; resume=true continues one)
  cache_dir: null                                  # feature statistics (default $LXL_CACHE_DIR or ~/.cache/lxl)
evaluation:
  # LXL's evaluation keeps only predictions whose centre lies inside the point-cloud range and whose projected
  # box overlaps the image (the authors' convert_valid_bboxes) before the official AP; false = every prediction.
  valid_box_filter: true
  exact_iou: false         # also report AP with the exact rotated IoU (beside the official numbers)

hydra:
  callbacks:
    output_guard:   # never over a finished run, never into a foreign folder, one process per folder
      _target_: lxl.harness.rundir.OutputDirGuard
  help:
    app_name: lxl-train
    header: "lxl-train: train and evaluate LXL / LXL-R (lxl ${lxl.version:}). Usage: lxl-train [key=value ...]"
    footer: "Docs: README.md. Hydra options: lxl-train --hydra-help. lxl's version: lxl-train --version."
  run:
    dir: ${paths.output_dir}
  sweep:
    dir: ${paths.output_dir}
    subdir: ${hydra.job.num}
  job:
    chdir: false

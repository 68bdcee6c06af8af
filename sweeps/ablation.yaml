# LXL paper, Table "Ablation studies on image feature lifting and radar assistance" (VoD validation set).
name: ablation
title: Ablation studies on image feature lifting and radar assistance
dataset_note: VoD validation set in the paper; here the dataset the preset uses (synthetic VoD layout by default)
mlflow_experiment: ablation
default_preset: paper
presets:
  paper:                      # the paper's schedule and model on the configured dataset
    experiment: lxl_vod
    overrides: []
  small:                      # CPU: the README's main job, make demo (3 seeds on 2 cores, fp32; docs/main_job.md)
    experiment: small         # model sizes and the budget-aware CPU schedule (conf/schedule/budget.yaml)
    overrides:
      - trainer.checkpoint_every=50
      # the budget B (docs/main_job.md §4-5): 390 optimiser steps, the lr decaying to zero at the last one
      - trainer.max_steps=390
  evidence:                   # make ablation: the small preset's recipe, 5 seeds, a validation set of 1000 frames
    experiment: evidence      # in 100 sequences (the same 300 training frames: 30 clips)
    overrides:
      - trainer.checkpoint_every=100
      # twice the quick look's budget, 2B = 780 steps (6 epochs of 150): the largest that 40 runs afford within
      # 2 hours on 2 cores; reports/budget.md: the camera rows reach 0.71-0.91 of their AP at 4B there, LXL-R 0.50
      - trainer.epochs=6
      - trainer.max_steps=780
  smoke:                      # tests
    experiment: smoke
    overrides:
      - trainer.epochs=1
      - trainer.max_steps=2
      - trainer.visualise_frames=0
axes:
  # the paper's five rows, depth_sampling (LXL's F' branch alone) and oracle_depth (its true-depth ceiling)
  view_transform: [lss_splat, sampling, depth_supervised, crn_occupancy, lxl_occupancy, depth_sampling, oracle_depth]
# Table rows that are not a value of the row axis: a name and the overrides that make the row, run with the same seeds
# (so the same data order and point augmentation) in the same multirun.
extra_rows:
  # LXL-R, radar only: the floor every image lift must beat (its view_transform is unused). It is validated after
  # every epoch: the report's learning curve (is training long enough for the cheapest model to have plateaued?).
  # Its final evaluation is of the model at the end, as every other row's (trainer.final_checkpoint=last): the best
  # of its validations would be chosen on the very set the table reports.
  lxl_r: [model=lxl_r, trainer.val_every=1, trainer.final_checkpoint=last]
seeds: [0, 1, 2, 3, 4]   # make demo takes the first 3, make ablation all 5
table:
  row_key: view_transform
  references: [depth_sampling, sampling]   # rows the report's paired differences are taken against (no radar assistance)
  row_header: [Image Feature Lifting Method, Radar Assistance]
  regions:
    entire_area: AP in the Entire Annotated Area (%)
    roi: AP in the Region of Interest (%)
  metrics: [Car_3d, Pedestrian_3d, Cyclist_3d, mAP_3d]
  metric_names: [Car, Pedestrian, Cyclist, mAP]
  rows:
    - key: lss_splat
      labels: [Splatting, None]
      paper: {entire_area: [38.05, 45.01, 68.12, 50.39], roi: [70.73, 54.92, 87.28, 70.98]}
    - key: sampling
      labels: [Sampling, None]
      paper: {entire_area: [42.63, 45.74, 74.30, 54.22], roi: [71.66, 52.05, 87.09, 70.27]}
    - key: depth_supervised
      labels: [Sampling, Depth Supervise]
      paper: {entire_area: [41.79, 48.71, 74.65, 55.05], roi: [71.05, 53.93, 88.18, 71.05]}
    - key: crn_occupancy
      labels: [Sampling, 3D Occupancy Grids (CRN)]
      paper: {entire_area: [42.01, 45.86, 76.07, 54.65], roi: [71.00, 50.70, 87.52, 69.74]}
    - key: lxl_occupancy
      labels: [Sampling, 3D Occupancy Grids (Ours)]
      paper: {entire_area: [42.33, 49.48, 77.12, 56.31], roi: [72.18, 58.30, 88.31, 72.93]}
    - key: depth_sampling
      labels: [Depth-based sampling, None]   # not a row of the paper's table (its F' branch alone)
      paper: null
    - key: oracle_depth                      # sanity row: the true depth instead of the predicted one (a ceiling)
      labels: [Depth-based sampling, Oracle depth (not in the paper)]
      paper: null
    - key: lxl_r                             # sanity row: no image at all
      labels: ["None (LXL-R: radar only; not in the paper)", None]
      paper: null

# LXL paper, Tables "generalization" (TJ4DRadSet test set, 3-D and BEV mAP within 70 m), "lighting breakdown"
# and "distance breakdown".
name: tj4d_main
title: LXL-R vs LXL on TJ4DRadSet
dataset_note: TJ4DRadSet test set in the paper; here the dataset the preset uses (synthetic TJ4D layout by default)
mlflow_experiment: tj4d_main
default_preset: paper
presets:
  paper:
    experiment: lxl_tj4d
    overrides: []
  small:
    experiment: small_tj4d    # model sizes and the CPU schedule (conf/schedule/cpu.yaml)
    overrides: []
  smoke:
    experiment: smoke_tj4d    # model size and schedule of conf/size/smoke.yaml, conf/schedule/smoke.yaml
    overrides: [trainer.epochs=1, trainer.max_steps=2, trainer.visualise_frames=0]
axes:
  model: [lxl_r, lxl]
seeds: [0, 1, 2]
table:
  row_key: model
  references: [lxl_r]   # the report's paired differences: LXL - LXL-R (what the camera adds)
  row_header: [Method, Modality]
  regions:
    within_70m: within 70 m
  metrics: [mAP_3d, mAP_bev]
  metric_names: [3D mAP, BEV mAP]
  rows:
    - key: lxl_r
      labels: [LXL-R, R]
      paper: {within_70m: [30.79, 38.42]}
    - key: lxl
      labels: [LXL, R+C]
      paper: {within_70m: [36.32, 41.20]}
breakdowns:
  - title: Lighting conditions (TJ4DRadSet)
    regions: {lighting_dark: Dark, lighting_standard: Standard, lighting_shiny: Shiny}
    metrics: [mAP_3d, mAP_bev]
    paper:
      lxl_r: {mAP_3d: [20.17, 30.76, 22.68], mAP_bev: [22.36, 35.47, 36.66]}
      lxl: {mAP_3d: [22.50, 45.74, 20.33], mAP_bev: [25.19, 49.55, 28.13]}
  - title: Object distance (TJ4DRadSet)
    regions: {dist_0_25: 0-25m, dist_25_50: 25-50m, dist_50_70: 50-70m}
    metrics: [mAP_3d, mAP_bev]
    paper:
      lxl_r: {mAP_3d: [36.62, 20.93, 9.48], mAP_bev: [43.69, 28.68, 14.81]}
      lxl: {mAP_3d: [47.30, 22.00, 14.55], mAP_bev: [51.69, 27.08, 17.85]}

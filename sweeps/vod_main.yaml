# LXL paper, Table "sota comparison": LXL-R vs LXL on the VoD validation set.
name: vod_main
title: LXL-R vs LXL on View-of-Delft
dataset_note: VoD validation set in the paper; here the dataset the preset uses (synthetic VoD layout by default)
mlflow_experiment: vod_main
default_preset: paper
presets:
  paper:
    experiment: lxl_vod
    overrides: []
  small:
    experiment: small         # model sizes and the CPU schedule (conf/schedule/cpu.yaml)
    overrides: []
  smoke:
    experiment: smoke
    overrides: [trainer.epochs=1, trainer.max_steps=2, trainer.visualise_frames=0]
axes:
  model: [lxl_r, lxl]
seeds: [0, 1, 2]
table:
  row_key: model
  references: [lxl_r]   # the report's paired differences: LXL - LXL-R (what the camera adds)
  row_header: [Method, Modality]
  regions:
    entire_area: AP in the Entire Annotated Area (%)
    roi: AP in the Region of Interest (%)
  metrics: [Car_3d, Pedestrian_3d, Cyclist_3d, mAP_3d]
  metric_names: [Car, Pedestrian, Cyclist, mAP]
  rows:
    - key: lxl_r
      labels: [LXL-R, R]
      paper: {entire_area: [32.75, 39.65, 68.13, 46.84], roi: [70.26, 47.34, 87.93, 68.51]}
      paper_fps: 44.7
    - key: lxl
      labels: [LXL, R+C]
      paper: {entire_area: [42.33, 49.48, 77.12, 56.31], roi: [72.18, 58.30, 88.31, 72.93]}
      paper_fps: 6.1

# Not a table of the paper: does training under bf16 autocast cost AP? The paired comparison behind the small preset's
# `trainer.precision: bf16` (conf/schedule/cpu.yaml). LXL (lxl_occupancy, the paper's model: radar, image lift and
# occupancy all under autocast) trained twice per seed, in fp32 and in bf16, with the same data order, point
# augmentation and BEV flips; lxl-report's paired frame bootstrap gives bf16 - fp32 with its 95 % CI.
name: precision
title: LXL trained in bf16 autocast vs fp32 (not a table of the paper)
dataset_note: the dataset the preset uses (synthetic VoD layout by default)
mlflow_experiment: precision
default_preset: small
presets:
  small:
    experiment: small
    overrides: [view_transform=lxl_occupancy]
  smoke:
    experiment: smoke
    overrides: [view_transform=lxl_occupancy, trainer.epochs=1, trainer.max_steps=2, trainer.visualise_frames=0]
axes:
  trainer.precision: [fp32, bf16]
seeds: [0]
table:
  row_key: trainer.precision
  references: [fp32]   # the report's paired differences: bf16 - fp32
  row_header: [Training precision]
  regions:
    entire_area: AP in the Entire Annotated Area (%)
    roi: AP in the Region of Interest (%)
  metrics: [Car_3d, Pedestrian_3d, Cyclist_3d, mAP_3d]
  metric_names: [Car, Pedestrian, Cyclist, mAP]
  rows:
    - key: fp32
      labels: [fp32]
      paper: null
    - key: bf16
      labels: [bf16 autocast]
      paper: null

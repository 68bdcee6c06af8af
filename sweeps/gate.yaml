# The illumination-gate study (docs/deployment.md): LXL and LXL-R trained on the small preset's world with low-sun
# glare in its over-exposed frames (conf/dataset/vod_synth_glare.yaml), the runs lxl-gate pairs to
# choose the gate on the train split and compare LXL, LXL-R and the gated model on validation (reports/gated.md).
# Not a table of the paper: the paper proposes the gate without measuring it.
name: gate
title: LXL and LXL-R in a world with glare (the illumination gate's runs)
dataset_note: synthetic VoD layout, the small preset's world with glare in its shiny frames
mlflow_experiment: gate
default_preset: small
presets:
  small:
    experiment: small
    overrides:
      - trainer.checkpoint_every=50
      - dataset=vod_synth_glare
  smoke:
    experiment: smoke
    overrides:
      - trainer.epochs=1
      - trainer.max_steps=2
      - trainer.visualise_frames=0
axes:
  view_transform: [lxl_occupancy]
extra_rows:
  lxl_r: [model=lxl_r]
seeds: [0, 1, 2]
table:
  row_key: view_transform
  references: [lxl_r]
  row_header: [Model, Image]
  regions:
    entire_area: AP in the Entire Annotated Area (%)
    roi: AP in the Region of Interest (%)
  metrics: [Car_3d, Pedestrian_3d, Cyclist_3d, mAP_3d]
  metric_names: [Car, Pedestrian, Cyclist, mAP]
  rows:
    - key: lxl_occupancy
      labels: [LXL, Camera + radar]
      paper: null
    - key: lxl_r
      labels: [LXL-R, None (radar only)]
      paper: null

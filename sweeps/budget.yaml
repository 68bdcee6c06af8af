# Not a table of the paper: does the small preset's recipe converge within the ablation's budget? Every row of the
# ablation (sweeps/ablation.yaml) with 2 seeds at the budget B = 390 optimiser steps (the main job's) and at 4B = 1560,
# each with its own schedule (conf/schedule/budget.yaml: the lr decays to zero at the run's last step), so AP(B) is
# what a run of B steps reaches, not a cut of a longer one. lxl-report's convergence section gives each row's
# normalised AP, AP(B) / AP(4B), with its two-stage interval, against the goal 0.85, and Kendall's tau between the
# rows' order at B and at 4B (docs/main_job.md §7).
# Cost: 32 runs (16 of 390 steps, 16 of 1560) in 4365 s with two jobs side by side on a 2-core AVX-512 + bf16 EPYC
# (lxl-sweep sweeps/budget.yaml --preset small --seeds 2 --launcher joblib --jobs 2 --output outputs/budget_small);
# about 3.5 hours on an AVX2-only EPYC in fp32; the 16 runs at 2B = 780 steps in 1465 s more. --rows runs a part
# of it; the others run into the same --output later, and the report takes every finished pair.
name: budget
title: Convergence within the budget, AP at B = 390 and at 4B = 1560 optimiser steps (not a table of the paper)
dataset_note: synthetic VoD layout, the small preset's world
mlflow_experiment: budget
default_preset: small
presets:
  small:
    experiment: small
    overrides: [trainer.checkpoint_every=150]
  smoke:                      # tests: B = 2, 4B = 8 steps
    experiment: smoke
    overrides: [trainer.visualise_frames=0, optim=adamw_linear, ~optim.scheduler.milestones]
axes:
  view_transform: []          # every row is an extra row: a lift (or LXL-R) at one of the two budgets
extra_rows:
  # run in this order (LXL-R first: the row the goal is hardest for), each row's B and 4B together
  lxl_r_B: [model=lxl_r, trainer.max_steps=390]
  lxl_r_4B: [model=lxl_r, trainer.epochs=11, trainer.max_steps=1560]
  depth_sampling_B: [view_transform=depth_sampling, trainer.max_steps=390]
  depth_sampling_4B: [view_transform=depth_sampling, trainer.epochs=11, trainer.max_steps=1560]
  lxl_occupancy_B: [view_transform=lxl_occupancy, trainer.max_steps=390]
  lxl_occupancy_4B: [view_transform=lxl_occupancy, trainer.epochs=11, trainer.max_steps=1560]
  sampling_B: [view_transform=sampling, trainer.max_steps=390]
  sampling_4B: [view_transform=sampling, trainer.epochs=11, trainer.max_steps=1560]
  lss_splat_B: [view_transform=lss_splat, trainer.max_steps=390]
  lss_splat_4B: [view_transform=lss_splat, trainer.epochs=11, trainer.max_steps=1560]
  depth_supervised_B: [view_transform=depth_supervised, trainer.max_steps=390]
  depth_supervised_4B: [view_transform=depth_supervised, trainer.epochs=11, trainer.max_steps=1560]
  crn_occupancy_B: [view_transform=crn_occupancy, trainer.max_steps=390]
  crn_occupancy_4B: [view_transform=crn_occupancy, trainer.epochs=11, trainer.max_steps=1560]
  oracle_depth_B: [view_transform=oracle_depth, trainer.max_steps=390]
  oracle_depth_4B: [view_transform=oracle_depth, trainer.epochs=11, trainer.max_steps=1560]
  # 2B = 780 steps, the budget an evidence run of 40 runs could afford on 2 cores (docs/main_job.md §7): the rows
  # the goal is hardest for first
  lxl_r_2B: [model=lxl_r, trainer.epochs=6, trainer.max_steps=780]
  depth_sampling_2B: [view_transform=depth_sampling, trainer.epochs=6, trainer.max_steps=780]
  lxl_occupancy_2B: [view_transform=lxl_occupancy, trainer.epochs=6, trainer.max_steps=780]
  sampling_2B: [view_transform=sampling, trainer.epochs=6, trainer.max_steps=780]
  lss_splat_2B: [view_transform=lss_splat, trainer.epochs=6, trainer.max_steps=780]
  depth_supervised_2B: [view_transform=depth_supervised, trainer.epochs=6, trainer.max_steps=780]
  crn_occupancy_2B: [view_transform=crn_occupancy, trainer.epochs=6, trainer.max_steps=780]
  oracle_depth_2B: [view_transform=oracle_depth, trainer.epochs=6, trainer.max_steps=780]
seeds: [0, 1]
convergence:
  goal: 0.85                  # AP(B) / AP(4B) of every row
  rows:                       # row: [its run at B, its run at 4B]
    lss_splat: [lss_splat_B, lss_splat_4B]
    sampling: [sampling_B, sampling_4B]
    depth_supervised: [depth_supervised_B, depth_supervised_4B]
    crn_occupancy: [crn_occupancy_B, crn_occupancy_4B]
    lxl_occupancy: [lxl_occupancy_B, lxl_occupancy_4B]
    depth_sampling: [depth_sampling_B, depth_sampling_4B]
    oracle_depth: [oracle_depth_B, oracle_depth_4B]
    lxl_r: [lxl_r_B, lxl_r_4B]
  intermediate_label: 2B = 780
  intermediate:               # row: its run at 2B (AP(2B) / AP(4B) beside the main ratio)
    lss_splat: lss_splat_2B
    sampling: sampling_2B
    depth_supervised: depth_supervised_2B
    crn_occupancy: crn_occupancy_2B
    lxl_occupancy: lxl_occupancy_2B
    depth_sampling: depth_sampling_2B
    oracle_depth: oracle_depth_2B
    lxl_r: lxl_r_2B
table:
  row_key: view_transform
  references: [depth_sampling_B, depth_sampling_4B]
  row_header: [Image Feature Lifting Method, Budget]
  regions:
    entire_area: AP in the Entire Annotated Area (%)
    roi: AP in the Region of Interest (%)
  metrics: [Car_3d, Pedestrian_3d, Cyclist_3d, mAP_3d]
  metric_names: [Car, Pedestrian, Cyclist, mAP]
  rows:
    - {key: lss_splat_B, labels: ["Splatting, None", "B = 390"], paper: null}
    - {key: lss_splat_2B, labels: ["Splatting, None", "2B = 780"], paper: null}
    - {key: lss_splat_4B, labels: ["Splatting, None", "4B = 1560"], paper: null}
    - {key: sampling_B, labels: ["Sampling, None", "B = 390"], paper: null}
    - {key: sampling_2B, labels: ["Sampling, None", "2B = 780"], paper: null}
    - {key: sampling_4B, labels: ["Sampling, None", "4B = 1560"], paper: null}
    - {key: depth_supervised_B, labels: ["Sampling, Depth Supervise", "B = 390"], paper: null}
    - {key: depth_supervised_2B, labels: ["Sampling, Depth Supervise", "2B = 780"], paper: null}
    - {key: depth_supervised_4B, labels: ["Sampling, Depth Supervise", "4B = 1560"], paper: null}
    - {key: crn_occupancy_B, labels: ["Sampling, 3D Occupancy Grids (CRN)", "B = 390"], paper: null}
    - {key: crn_occupancy_2B, labels: ["Sampling, 3D Occupancy Grids (CRN)", "2B = 780"], paper: null}
    - {key: crn_occupancy_4B, labels: ["Sampling, 3D Occupancy Grids (CRN)", "4B = 1560"], paper: null}
    - {key: lxl_occupancy_B, labels: ["Sampling, 3D Occupancy Grids (Ours)", "B = 390"], paper: null}
    - {key: lxl_occupancy_2B, labels: ["Sampling, 3D Occupancy Grids (Ours)", "2B = 780"], paper: null}
    - {key: lxl_occupancy_4B, labels: ["Sampling, 3D Occupancy Grids (Ours)", "4B = 1560"], paper: null}
    - {key: depth_sampling_B, labels: ["Depth-based sampling, None", "B = 390"], paper: null}
    - {key: depth_sampling_2B, labels: ["Depth-based sampling, None", "2B = 780"], paper: null}
    - {key: depth_sampling_4B, labels: ["Depth-based sampling, None", "4B = 1560"], paper: null}
    - {key: oracle_depth_B, labels: ["Depth-based sampling, Oracle depth", "B = 390"], paper: null}
    - {key: oracle_depth_2B, labels: ["Depth-based sampling, Oracle depth", "2B = 780"], paper: null}
    - {key: oracle_depth_4B, labels: ["Depth-based sampling, Oracle depth", "4B = 1560"], paper: null}
    - {key: lxl_r_B, labels: ["None (LXL-R: radar only)", "B = 390"], paper: null}
    - {key: lxl_r_2B, labels: ["None (LXL-R: radar only)", "2B = 780"], paper: null}
    - {key: lxl_r_4B, labels: ["None (LXL-R: radar only)", "4B = 1560"], paper: null}

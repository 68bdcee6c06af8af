# The lift x radar-assistance grid: the lifting families the 4D-radar + camera detectors moved to after LXL, under
# one detector, one dataset and one evaluator, each with the radar assistances that make sense for it
# (lxl/view_transform/assist.py; docs/view_transforms.md). Not a table of the LXL paper: there is no "paper" column.
#
# Cells run (rows):
#   depth-based sampling x {none, LXL occupancy, depth supervision}: the paper's depth_sampling, lxl_occupancy and
#       depth_supervised rows (lxl_occupancy and depth_supervised are the presets of depth_sampling x occupancy /
#       depth_supervision: the same model);
#   lss_splat, radar_depth_lss x {none, occupancy, depth_supervision};
#   oft, deformable_attention x {none, occupancy}; deformable_attention with radar-initialised queries;
#   LXL-R (radar only) as the floor.
# Cells skipped, and why:
#   oft / deformable_attention x depth_supervision: neither has a depth distribution to supervise;
#   plain sampling x none: in sweeps/ablation.yaml (the paper's row), as crn_occupancy and oracle_depth (the sanity
#       ceiling); plain sampling x occupancy (view_transform=sampling assist=occupancy, cat(F, F * O)): not run, to
#       keep the grid within the CPU budget; LXL's own cell is the depth-based one above; plain sampling x depth
#       supervision: plain sampling has no depth distribution; CRN's frustum occupancy as an assistance of the other
#       lifts: it is defined on the sampling family's frustum (a per-camera occupancy resampled at voxel centres),
#       not on a voxel volume.
#
# Reference values: other_detectors (at the end) lists what other detectors report on the VoD validation set with
# these lifts; lxl-report prints them in a table of their own, headed as another detector's result, never as ours.
# radar_depth_lss is the lift of RCBEVDet, RaCFormer and LXLv2; no VoD number of theirs is recorded here.
name: lifts
title: Image lifting families after LXL x radar assistance
dataset_note: the dataset the preset uses (synthetic VoD layout by default); no paper reports this grid
mlflow_experiment: lifts
default_preset: small
presets:
  paper:
    experiment: lxl_vod
    overrides: []
  small:                      # CPU; the schedule is conf/schedule/cpu.yaml
    experiment: small
    overrides:
      - trainer.checkpoint_every=50
  smoke:                      # tests
    experiment: smoke
    overrides:
      - trainer.epochs=1
      - trainer.max_steps=2
      - trainer.visualise_frames=0
axes:
  # the assist=none cells of the new lifts, and the sampling family's three cells (paper rows)
  view_transform: [depth_sampling, lxl_occupancy, depth_supervised, lss_splat, radar_depth_lss, oft,
                   deformable_attention]
extra_rows:
  lss_splat.occupancy: [view_transform=lss_splat, assist=occupancy]
  lss_splat.depth_supervision: [view_transform=lss_splat, assist=depth_supervision]
  radar_depth_lss.occupancy: [view_transform=radar_depth_lss, assist=occupancy]
  radar_depth_lss.depth_supervision: [view_transform=radar_depth_lss, assist=depth_supervision]
  oft.occupancy: [view_transform=oft, assist=occupancy]
  deformable_attention.occupancy: [view_transform=deformable_attention, assist=occupancy]
  deformable_attention.radar_queries: [view_transform=deformable_attention, view_transform.query_init=radar]
  lxl_r: [model=lxl_r]
seeds: [0, 1]
table:
  row_key: view_transform
  # the paired differences: against the unassisted sampling and splatting, each new lift alone (what its assistances
  # add) and the radar-only floor
  references: [depth_sampling, lss_splat, radar_depth_lss, oft, deformable_attention, lxl_r]
  row_header: [Image Feature Lifting Method, Radar Assistance]
  regions:
    entire_area: AP in the Entire Annotated Area (%)
    roi: AP in the Region of Interest (%)
  metrics: [Car_3d, Pedestrian_3d, Cyclist_3d, mAP_3d]
  metric_names: [Car, Pedestrian, Cyclist, mAP]
  rows:
    - key: depth_sampling
      labels: [Depth-based sampling, None]
      paper: null
    - key: lxl_occupancy
      labels: [Depth-based sampling, LXL 3D occupancy]
      paper: null
    - key: depth_supervised
      labels: [Depth-based sampling, Depth supervision]
      paper: null
    - key: lss_splat
      labels: [Splatting (LSS), None]
      paper: null
    - key: radar_depth_lss
      labels: [Splatting on radar-guided depth, None]
      paper: null
    - key: oft
      labels: [OFT (box averages), None]
      paper: null
    - key: deformable_attention
      labels: [Deformable spatial cross-attention, None]
      paper: null
    - key: lss_splat.occupancy
      labels: [Splatting (LSS), LXL 3D occupancy]
      paper: null
    - key: lss_splat.depth_supervision
      labels: [Splatting (LSS), Depth supervision]
      paper: null
    - key: radar_depth_lss.occupancy
      labels: [Splatting on radar-guided depth, LXL 3D occupancy]
      paper: null
    - key: radar_depth_lss.depth_supervision
      labels: [Splatting on radar-guided depth, Depth supervision]
      paper: null
    - key: oft.occupancy
      labels: [OFT (box averages), LXL 3D occupancy]
      paper: null
    - key: deformable_attention.occupancy
      labels: [Deformable spatial cross-attention, LXL 3D occupancy (on the attention weights)]
      paper: null
    - key: deformable_attention.radar_queries
      labels: [Deformable spatial cross-attention, Radar BEV queries]
      paper: null
    - key: lxl_r
      labels: ["None (LXL-R: radar only)", None]
      paper: null
# Other detectors' published results with these lifts (VoD validation set, 3-D mAP over Car, Pedestrian, Cyclist;
# entire annotated area / region of interest). Another detector's numbers, with its own backbone, radar branch,
# schedule and the real data: not ours, not comparable with a synthetic run.
other_detectors:
  - {detector: SGDet3D, row: deformable_attention, dataset: VoD val, metric: 3D mAP, entire_area: 59.75, roi: 77.42,
     note: "BEVFormer-style spatial cross-attention (ZFusion and Doracamom use it too)"}
  - {detector: RPGFusion, row: deformable_attention.radar_queries, dataset: VoD val, metric: 3D mAP,
     entire_area: 69.31, roi: 86.20, note: "spatial cross-attention with radar-prior BEV queries"}
  - {detector: RCFusion, row: oft, dataset: VoD val, metric: 3D mAP, entire_area: 49.65, roi: 69.23,
     note: "orthographic feature transform"}

# lxl-bench's acceptance thresholds (not a Hydra config: read by lxl.bench.targets.load_thresholds;
# `lxl-bench --thresholds FILE` judges against another file of the same keys). Every key is required.

targets:
  lift_speedup_min: 10.0         # lxl_occupancy lift, fast vs literal forward: at least this speed-up
  lss_pooling_speedup_min: 20.0  # lss_splat pooling, ranks + embedding_bag vs materialise-then-scatter
  floor_ratio_max: 1.5           # whole LXL, fp32: latency / compute floor at most this
  cuda_lxl_fps_min: 30.0         # LXL at the paper preset on one GPU (--device cuda; best precision): 5x the paper's
                                 # 6.1 FPS on a V100; the goal is set for one H100
  cuda_lxl_r_fps_min: 200.0      # LXL-R likewise

precision:                       # the bf16-vs-fp32 AP check (lxl.bench.precision.PrecisionTolerance)
  max_ap_diff: 0.5               # |AP fp32 - AP bf16| (points) of any class / metric of a compared region
  min_gt_per_class: 200          # a region is compared only with this many valid GT per class (the primary must)
  min_fp32_primary: 10.0         # fp32 headline mAP at least this (an untrained model is no comparison)
  min_matched_share: 0.95        # share of fp32 detections with a bf16 one within match_radius_m
  max_mean_score_diff: 0.02      # mean |score difference| of matched detections
  max_mean_centre_shift_m: 0.05  # mean BEV centre shift of matched detections (m)
  score_min: 0.3                 # detections below this score are left out of the agreement
  match_radius_m: 0.5            # BEV centre distance of a match (m)

# The paper's schedule (LXL_vod.py): 80 epochs, batch 6, gradient clipping 10, validation every epoch.
defaults:
  - trainer_schema
  - _self_
epochs: 80
batch_size: 6
eval_batch_size: 2
num_workers: 2
grad_clip: 10.0
val_every: 1             # epochs; 0 = only after the last epoch
max_steps: null          # stop early after this many optimiser steps (smoke runs)
limit_val_frames: null   # evaluate on the first N validation frames only
log_every: 10            # steps between MLflow loss logs
checkpoint_every: 200    # steps between checkpoints (also written at the end of every epoch)
precision: fp32          # fp32 | bf16 (CPU/GPU autocast) | fp16 (GPU autocast)
feature_cache: null      # fp16 | bf16: frozen backbone + neck outputs computed once on disk (lxl.harness.feature_cache)
device: auto             # auto = cuda if available, else cpu
progress: true
visualise_frames: 3      # validation frames drawn as artifacts (image + BEV)
distance_bins: [0, 25, 50, 70]   # breakdown regions of the final evaluation (null to skip)
tag_key: lighting               # per-frame tag breakdown of the final evaluation (null to skip)

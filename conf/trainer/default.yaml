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
max_steps: null          # stop after this many optimiser steps: the run's budget (a step schedule such as
                         # optim=adamw_linear decays to zero at it)
ema: null                # EMA of the weights, evaluated and kept as the best checkpoint: its horizon as a fraction
                         # of the run's steps (e.g. 0.1), null = off (lxl.harness.recipe.WeightEMA)
precise_bn: 0            # training batches over which the evaluated model's BatchNorm statistics are recomputed
                         # before each validation (0 = off; lxl.harness.recipe.precise_batchnorm)
limit_val_frames: null   # evaluate on the first N validation frames only
log_every: 10            # steps between MLflow loss logs
checkpoint_every: 200    # steps between checkpoints (also written at the end of every epoch)
precision: fp32          # fp32 | bf16 (CPU/GPU autocast) | fp16 (GPU autocast)
feature_cache: null      # fp16 | bf16: frozen backbone + neck outputs computed once on disk (lxl.harness.feature_cache)
device: auto             # auto = cuda if available, else cpu
deterministic: false     # deterministic algorithms where torch has them (an op without one warns, naming itself, in
                         # train.log); cuDNN autotuning off; cuBLAS's fixed workspace (lxl.harness.runtime)
fast_step: false         # the same step with sums in another order (fused AdamW, the PFN's batch norm on rows, a 1x1
                         # height-compression conv as one matmul): equal within fp32 rounding, not bit for bit, so off
                         # where a committed report must reproduce (docs/performance.md §7)
final_checkpoint: best   # best: the final evaluation evaluates the best validated checkpoint (mmdet3d's save_best);
                         # last: the model at the end (per-epoch validations are then a learning curve, not a choice
                         # made on the set that is reported)
progress: true
visualise_frames: 3      # validation frames drawn as artifacts (image + BEV)
distance_bins: [0, 25, 50, 70]   # breakdown regions of the final evaluation (null to skip)
tag_key: lighting               # per-frame tag breakdown of the final evaluation (null to skip)

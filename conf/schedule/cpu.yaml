# @package _global_
# The CPU schedule of the small presets (experiment/small*.yaml): 3 epochs of batch 2 in the main process (450
# optimiser steps on the small preset's 300 training frames), lr 2e-3 decayed x0.1 after epoch 2, bf16 autocast where
# the machine runs bf16 natively and fp32 elsewhere (precision: auto; the paired comparison of the two:
# sweeps/precision.yaml, reports/precision.md; each run records the precision it ran in as the MLflow tag
# `precision`), validation only after the last epoch, no progress bars.
trainer:
  epochs: 3
  batch_size: 2
  num_workers: 0
  val_every: 0
  precision: auto    # bf16 where the CPU (AVX512-BF16 / AMX) or GPU runs it natively, else fp32
  progress: false
optim:
  optimizer:
    lr: 2.0e-3
  scheduler:
    milestones: [2]   # epochs

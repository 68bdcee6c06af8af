# @package _global_
# The CPU schedule of the small presets (experiment/small*.yaml): 3 epochs of batch 2 in the main process (450
# optimiser steps on the small preset's 300 training frames), lr 2e-3 decayed x0.1 after epoch 2, bf16 autocast
# (its paired comparison with fp32: sweeps/precision.yaml, reports/precision.md), validation only after the last
# epoch, no progress bars.
trainer:
  epochs: 3
  batch_size: 2
  num_workers: 0
  val_every: 0
  precision: bf16
  progress: false
optim:
  optimizer:
    lr: 2.0e-3
  scheduler:
    milestones: [2]   # epochs

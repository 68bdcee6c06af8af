# @package _global_
# The CPU schedule of the small presets (experiment/small*.yaml): 4 epochs of batch 2 in the main process, lr 2e-3
# decayed x0.1 after epoch 3, validation only after the last epoch, no progress bars.
trainer:
  epochs: 4
  batch_size: 2
  num_workers: 0
  val_every: 0
  progress: false
optim:
  optimizer:
    lr: 2.0e-3
  scheduler:
    milestones: [3]   # epochs

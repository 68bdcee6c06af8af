# @package _global_
# The schedule of the smoke presets (experiment/smoke*.yaml, for tests): 2 epochs of batch 2, a checkpoint every
# step, one visualised frame, lr decayed after epoch 1.
trainer:
  epochs: 2
  batch_size: 2
  num_workers: 0
  log_every: 1
  checkpoint_every: 1
  progress: false
  visualise_frames: 1
optim:
  scheduler:
    milestones: [1]

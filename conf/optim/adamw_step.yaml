# AdamW lr 1e-3, weight decay 0.01, step decay x0.1 at epochs 35 and 45 (LXL's schedule). The authors' config
# also cycles AdamW's beta1 (mmcv cyclic momentum: 0.9 -> 0.805 over the first 40 % of the iterations and back).
defaults:
  - optim_schema
  - _self_
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  weight_decay: 0.01
  betas: [0.9, 0.999]
scheduler:
  _target_: torch.optim.lr_scheduler.MultiStepLR
  _partial_: true
  milestones: [35, 45]   # epochs
  gamma: 0.1
momentum_cycle:
  enabled: true
  target_ratio: [0.8947368421052632, 1.0]   # 0.85 / 0.95, 1
  step_ratio_up: 0.4

# lxl-eval: evaluate a checkpoint on a split. The model and data settings come from the checkpoint itself (the
# resolved config it stores); this file only adds what to evaluate and where to write.
defaults:
  - train
  - eval_schema
  - _self_

checkpoint: ???        # path to a checkpoint (e.g. outputs/<run>/checkpoints/best.pt)
split: val             # split of the checkpoint's dataset to evaluate
dataset_root: null     # evaluate on another copy / the real dataset instead (same layout)
tracking:
  experiment: lxl_eval
hydra:
  help:
    app_name: lxl-eval
    header: "lxl-eval: evaluate a checkpoint with the official metrics (lxl ${lxl.version:}). Usage: lxl-eval checkpoint=PATH [split=val] [key=value ...]"

# lxl-pretrain: the image backbone + neck pretrained on a separate synthetic set with a 2-D box task (LXL's frozen
# COCO YOLOX-S, emulated; docs/pretraining.md). The presets (experiment=..., size=...) give the encoder's sizes
# (image.*) and the image size and scale (dataset.*), so the checkpoint fits the detector of the same preset.
# A training run with image.checkpoint=pretrain uses this recipe with its own dataset, image and paths settings.
# PretrainConfig (lxl/harness/schema.py) types every key of `pretrain`.
defaults:
  - train
  - pretrain_schema
  - _self_

pretrain:
  data:                                   # the pretraining set: lxl.data.synthetic in the dataset's layout
    format: ${dataset.kind}
    seed: 1000                            # its own seed: never the detector's train/val frames
    frames: 400                           # the generator holds out val_fraction of them (scored, never trained on)
    val_fraction: 0.25                    # its own split (not the detector's dataset.synth.val_fraction)
    image_size: ${dataset.image_size}     # written at the real camera size (the label files' 2-D boxes)
    image_scale: ${dataset.image_scale}   # and loaded at the preset's scale, as the detector loads its images
    root: ${paths.data_dir}/pretrain_${pretrain.data.format}_${pretrain.data.frames}f_${pretrain.data.image_size.0}x${pretrain.data.image_size.1}${lxl.world_suffix:${dataset.synth}}_s${pretrain.data.seed}
  classes: ${dataset.classes}             # whose 2-D boxes are learnt
  image_mean: ${dataset.image_mean}       # the detector's input normalisation
  image_std: ${dataset.image_std}
  seed: 0                                 # weights, frame order and flips
  epochs: 8
  batch_size: 8
  lr: 4.0e-3                              # AdamW; linear warm-up, then cosine to 5 %
  weight_decay: 0.05
  warmup_steps: 20
  grad_clip: 10.0
  flip_prob: 0.5                          # horizontal flips
  cache_images: true                      # keep the scaled images in memory (not part of the cache hash)
  checkpoint_every: 20                    # steps between resume checkpoints (not part of the cache hash)
  progress: true                          # tqdm bars (not part of the cache hash)
  head:                                   # lxl.image.pretrain_head.CenterNet2DHead
    feat_channels: ${image.neck_channels}
    min_overlap: 0.7                      # CenterNet's Gaussian radius
  decode:                                 # for the held-out 2-D AP
    top_k: 100                            # peaks per level
    nms_iou: 0.6                          # class-wise, across levels
    max_per_image: 100
    score_threshold: 0.01

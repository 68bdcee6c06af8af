# CSPDarknet + YOLOX-PAFPN (YOLOX-S widths/depths) and LXL's shared 1x1 projection to C_I.
defaults:
  - image_schema
  - _self_
deepen_factor: 0.33
widen_factor: 0.5
neck_channels: 128
num_csp_blocks: 1
channels: 384            # C_I (every level)
checkpoint: null         # a local mmdetection YOLOX checkpoint (.pth); nothing is downloaded
freeze: auto             # auto = freeze backbone + neck iff a checkpoint is given (LXL)
norm_eval: false         # false = LXL's published behaviour (frozen BN still updates its running stats)

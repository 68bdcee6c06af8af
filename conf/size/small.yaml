# @package _global_
# The CPU model size of the small presets (experiment/small*.yaml): fewer pillars, narrow radar, image, fusion and
# head widths, and a 1x1 first conv in the lifts' height compression. Every other value is the paper's. The fusion
# output, the head widths and the 1x1 are the CPU budget's cuts (docs/main_job.md §2): on a CPU without native bf16,
# the head's 15 branch convs, the fusion's 3x3 conv and the 3x3 conv from Z x C_I channels were the largest items of
# a training step.
radar:
  pillar:
    max_pillars: [4000, 8000]
    feat_channels: [32]
  second:
    out_channels: [32, 64, 128]
    layer_nums: [2, 3, 3]
  fpn:
    out_channels: [16, 16, 16]   # concatenated: C_P = 48 = C_I (image.channels), as C_P = C_I = 384 in the paper
image:
  widen_factor: 0.125
  neck_channels: 32
  channels: 48                 # C_I = C_P
fusion:
  out_channels: 32
head:
  share_conv_channel: 16
  head_conv: 16
model:
  compress_kernel: 1           # Z x C_I -> C_I by a learnt 1x1 (as OFT's), then the 3x3 convs at C_I

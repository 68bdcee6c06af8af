# Options of `deformable_attention`: its class takes them without defaults; this file is their one place (C_P of the
# radar BEV, for query_init: radar, is wired by the builder).
name: deformable_attention
num_layers: 1          # encoder layers (1-3; BEVFormer: 6 with temporal self-attention, the radar-camera
                       # detectors after LXL 1-3)
num_heads: 4           # attention heads (divide C_I; BEVFormer: 8)
num_points: 2          # sampling points per reference height, level and head (BEVFormer: 8 over 4 heights)
ffn_ratio: 2.0         # FFN hidden width = 2 C_I (BEVFormer: 512 for C = 256)
dropout: 0.1           # BEVFormer's
query_init: learned    # learned: a BEV embedding | radar: the radar BEV through a 1x1 projection (RPGFusion, SGDet3D)
assist: none           # radar assistance (lxl/view_transform/assist.py): none | occupancy (no depth: no
                       # depth_supervision)

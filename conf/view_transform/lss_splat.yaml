# Options of `lss_splat`: its class takes them without defaults; this file is their one place.
name: lss_splat
num_convs: 3            # height compression: 3 x (3x3 conv, BN, ReLU)
assist: none            # radar assistance (lxl/view_transform/assist.py; `assist=<name>` picks conf/assist/<name>):
                        # none (the paper's "Splatting / None" row) | occupancy | depth_supervision
depth_loss_weight: 3.0  # with assist: depth_supervision, the BEVDepth depth-loss weight (as depth_supervised)
impl: fast              # fast: cached geometry + embedding_bag (BEVPool-v2) | literal: materialise the lift + index_add
cache_size: 16          # calibrations whose frustum geometry is kept

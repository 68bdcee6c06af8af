# Options of `depth_sampling`: its class takes them without defaults; this file is their one place.
name: depth_sampling
num_convs: 3    # height compression: 3 x (3x3 conv, BN, ReLU)
impl: fast      # fast: cached look-up table + one embedding_bag | literal: grid_sample (the oracle)
cache_size: 16  # calibrations whose look-up table is kept
assist: none            # radar assistance (lxl/view_transform/assist.py; `assist=<name>`): none (this row) |
                        # occupancy (= lxl_occupancy) | depth_supervision (= depth_supervised)
depth_loss_weight: 3.0  # with assist: depth_supervision, the BEVDepth depth-loss weight (as depth_supervised)

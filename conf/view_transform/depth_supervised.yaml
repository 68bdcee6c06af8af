# Options of `depth_supervised`: its class takes them without defaults; this file is their one place.
name: depth_supervised
num_convs: 3            # height compression: 3 x (3x3 conv, BN, ReLU), as depth_sampling
depth_loss_weight: 3.0  # BEVDepth / CRN depth-loss weight; logged as vt/depth
impl: fast              # fast: cached look-up table + one embedding_bag | literal: grid_sample (the oracle)
cache_size: 16          # calibrations whose look-up table is kept

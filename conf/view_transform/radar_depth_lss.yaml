# Options of `radar_depth_lss`: its class takes them without defaults; this file is their one place.
name: radar_depth_lss
num_convs: 3                   # height compression: 3 x (3x3 conv, BN, ReLU)
radar_embed: 16                # channels of the radar encoder (1x1 conv over the 3 sparse radar maps)
value_features: [rcs, power]   # the first of these point columns the dataset has fills the third radar map
                               # (VoD: rcs; TJ4DRadSet: power)
assist: none                   # radar assistance (lxl/view_transform/assist.py): none | occupancy | depth_supervision
depth_loss_weight: 3.0         # with assist: depth_supervision, the BEVDepth depth-loss weight (as depth_supervised)
impl: fast                     # the splat: fast (cached geometry + embedding_bag) | literal (index_add; the oracle)
cache_size: 16                 # calibrations whose frustum geometry is kept

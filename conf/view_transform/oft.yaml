# Options of `oft`: its class takes them without defaults; this file is their one place.
name: oft
num_convs: 3        # height compression: a 1x1 conv over the folded Z x C channels (OFT's learnt height collapse),
collapse_kernel: 1  # then 2 x (3x3 conv, BN, ReLU) as every lift
assist: none        # radar assistance (lxl/view_transform/assist.py): none | occupancy (no depth: no depth_supervision)
impl: fast          # fast: integral images (cumsum) + one embedding_bag | literal: explicit box means (the oracle)
cache_size: 16      # calibrations whose box table is kept

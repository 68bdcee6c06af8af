# Options of `sampling`: its class takes them without defaults; this file is their one place.
name: sampling
num_convs: 3    # height compression: 3 x (3x3 conv, BN, ReLU)
impl: fast      # fast: cached look-up table + one embedding_bag | literal: grid_sample (the oracle)
cache_size: 16  # calibrations whose look-up table is kept
assist: none    # radar assistance (lxl/view_transform/assist.py; `assist=<name>`): none (the paper's row) | occupancy

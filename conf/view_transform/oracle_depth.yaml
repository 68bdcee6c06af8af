# Options of `oracle_depth`: its class takes them without defaults; this file is their one place. It needs the
# dataset's true depth maps (`true_depth`): the data pipeline loads them for it (synthetic datasets only).
name: oracle_depth
num_convs: 3    # height compression: 3 x (3x3 conv, BN, ReLU), as depth_sampling
impl: fast      # fast: cached look-up table + one embedding_bag | literal: grid_sample (the oracle)
cache_size: 16  # calibrations whose look-up table is kept

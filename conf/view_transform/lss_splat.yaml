# Options of `lss_splat`: its class takes them without defaults; this file is their one place.
name: lss_splat
num_convs: 3     # height compression: 3 x (3x3 conv, BN, ReLU)
impl: fast       # fast: cached geometry + embedding_bag (BEVPool-v2) | literal: materialise the lift + index_add
cache_size: 16   # calibrations whose frustum geometry is kept

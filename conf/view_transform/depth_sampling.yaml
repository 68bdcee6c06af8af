name: depth_sampling
num_convs: 3   # height compression: 3 x (3x3 conv, BN, ReLU)

name: depth_supervised
num_convs: 3            # height compression: 3 x (3x3 conv, BN, ReLU), as depth_sampling
depth_loss_weight: 3.0  # BEVDepth / CRN depth-loss weight; logged as vt/depth

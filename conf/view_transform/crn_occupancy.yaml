# Options of `crn_occupancy`: its class takes them without defaults; this file is their one place.
name: crn_occupancy
num_convs: 3                          # height compression: 3 x (3x3 conv, BN, ReLU) over 2 * C_I per height bin
frustum_level: 1                      # index into the image strides (8, 16, 32): voxelise into the stride-16 frustum
occ_channels: 16                      # width of the 3-D convs
occ_layers: 3                         # 3 x (Conv3d 3x3x3, BN, ReLU), then Conv3d 1x1x1 -> 1 and a sigmoid
occ_prior: 0.01                       # initial occupancy: final bias logit(0.01) = -4.595 (CRN)
# The 3-D convs' outputs (every block and the occupancy) are kept on the occupied frustum cells dilated by this many
# cells (Chebyshev distance over depth bin, row, column), as sparse convs would, and are zero elsewhere: 0 = occupied
# cells only (submanifold sparse convs), r > 0 = also their (2r+1)^3 neighbourhood, null = no mask (dense convs
# spread occupancy into every empty cell). With a mask the convs run on the kept cells only, BatchNorm statistics
# over them (as sparse convs' BatchNorm over the active sites).
occ_mask_radius: 0
point_features: ${dataset.features}   # radar point columns (x, y, z first); sets the frustum-cell input width
impl: fast                            # fast: cached look-up table + embedding_bag | literal: grid_sample (oracle)
cache_size: 16                        # calibrations whose look-up table is kept

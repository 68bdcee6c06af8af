# @package _global_
# The radar assistance `none` of the lift x assistance axis (lxl/view_transform/assist.py): sets the view transform's
# `assist` option. Only for a lift that offers it (its class's `assists`; `lxl_occupancy` and
# `depth_supervised` are the presets of depth_sampling x occupancy / depth_supervision).
view_transform:
  assist: none

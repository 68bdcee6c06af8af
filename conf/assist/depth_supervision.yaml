# @package _global_
# The radar assistance `depth_supervision` of the lift x assistance axis (lxl/view_transform/assist.py): sets the view transform's
# `assist` option. Only for a lift that offers it (its class's `assists`; the six paper rows name their own).
view_transform:
  assist: depth_supervision

name: concat
num_convs: 2
out_channels: 384

"""YOLOX PAFPN image neck, with mmdetection's module tree and state-dict key names.

LXL (Sec. III-B) feeds the three CSPDarknet maps C3..C5 through the YOLOX-S path-aggregation FPN
(``mmdet/models/necks/yolox_pafpn.py``; ``docs/model.md`` §2): a top-down pass (1x1 reduce, nearest x2
upsample, concat with the lateral, CSPLayer) followed by a bottom-up pass (3x3 stride-2 conv, concat with the reduced
top-down map, CSPLayer), and one 1x1 ``out_convs`` per level. All CSPLayers here have no identity shortcut.

Shapes (YOLOX-S): (B, 128, H/8, W/8), (B, 256, H/16, W/16), (B, 512, H/32, W/32) -> 3 x (B, 128, H/s, W/s).

Differs from mmdet only for inputs whose side is not a multiple of 32: there the x2-upsampled map is one row/column
larger than the lateral map and is cropped at the bottom/right (mmdet would fail in ``torch.cat``). For multiples of
32 (what :class:`lxl.data.torch_data.Collate` produces) the forward is mmdet's.
"""

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from lxl.image.backbone import ConvModule, CSPLayer


class YOLOXPAFPN(nn.Module):
    """Path-aggregation FPN of YOLOX.

    Module lists are indexed as in mmdet: ``reduce_layers[j]`` / ``top_down_blocks[j]`` go from the coarsest level
    down (``j = 0`` reduces C5), ``downsamples[j]`` / ``bottom_up_blocks[j]`` go from the finest level up and
    ``out_convs[i]`` belongs to level ``i`` (finest first).

    Args:
        in_channels: channels of the input maps, finest first (YOLOX-S: 128, 256, 512).
        out_channels: channels of every output map (YOLOX-S: 128).
        num_csp_blocks: bottlenecks per CSPLayer (YOLOX-S: 1, i.e. ``round(3 * 0.33)``).

    Attributes:
        in_channels: as given.
        out_channels: channels of every output map.
    """

    def __init__(self, in_channels: Sequence[int], out_channels: int, num_csp_blocks: int) -> None:
        super().__init__()
        self.in_channels: tuple[int, ...] = tuple(int(c) for c in in_channels)
        self.out_channels = int(out_channels)
        ch = self.in_channels
        if len(ch) < 2:
            raise ValueError(f"YOLOXPAFPN: in_channels: expected at least 2 levels, got {ch}")
        self.upsample = nn.Upsample(scale_factor=2, mode="nearest")
        self.reduce_layers = nn.ModuleList()
        self.top_down_blocks = nn.ModuleList()
        for idx in range(len(ch) - 1, 0, -1):
            self.reduce_layers.append(ConvModule(ch[idx], ch[idx - 1], 1))
            self.top_down_blocks.append(CSPLayer(ch[idx - 1] * 2, ch[idx - 1], num_blocks=num_csp_blocks,
                                                 add_identity=False))
        self.downsamples = nn.ModuleList()
        self.bottom_up_blocks = nn.ModuleList()
        for idx in range(len(ch) - 1):
            self.downsamples.append(ConvModule(ch[idx], ch[idx], 3, stride=2, padding=1))
            self.bottom_up_blocks.append(CSPLayer(ch[idx] * 2, ch[idx + 1], num_blocks=num_csp_blocks,
                                                  add_identity=False))
        self.out_convs = nn.ModuleList(ConvModule(c, self.out_channels, 1) for c in ch)

    def forward(self, inputs: Sequence[Tensor]) -> tuple[Tensor, ...]:
        """Fuse the backbone levels.

        Args:
            inputs: L maps, finest first; level i is (B, in_channels[i], h_i, w_i) with h_{i+1} = ceil(h_i / 2).

        Returns:
            L maps (B, out_channels, h_i, w_i), finest first.
        """
        n = len(self.in_channels)
        if len(inputs) != n:
            raise ValueError(f"YOLOXPAFPN: expected {n} input levels, got {len(inputs)}")
        for i, (x, c) in enumerate(zip(inputs, self.in_channels)):
            if x.dim() != 4 or x.shape[1] != c:
                raise ValueError(f"YOLOXPAFPN: level {i}: expected (B, {c}, h, w), got shape {tuple(x.shape)}")
        # top-down: inner[0] is always the current coarsest map; it is replaced by its reduced version, which the
        # bottom-up pass concatenates with (as in mmdet)
        inner = [inputs[-1]]
        for idx in range(n - 1, 0, -1):
            j = n - 1 - idx
            high = self.reduce_layers[j](inner[0])
            inner[0] = high
            low = inputs[idx - 1]
            up = self.upsample(high)[..., : low.shape[-2], : low.shape[-1]]  # crop: only for odd-sized low maps
            inner.insert(0, self.top_down_blocks[j](torch.cat((up, low), dim=1)))  # (B, 2 * in_channels[idx-1], ..)
        # bottom-up
        outs = [inner[0]]
        for idx in range(n - 1):
            down = self.downsamples[idx](outs[-1])
            outs.append(self.bottom_up_blocks[idx](torch.cat((down, inner[idx + 1]), dim=1)))  # (B, 2*in[idx], ..)
        return tuple(conv(x) for conv, x in zip(self.out_convs, outs))

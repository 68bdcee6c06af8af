"""CSPDarknet, the YOLOX image backbone, with mmdetection's module tree and state-dict key names.

LXL (Xiong et al., IEEE T-IV 2023, Sec. III-B "Image Branch") uses the YOLOX-S backbone (``deepen_factor=0.33``,
``widen_factor=0.5``) pre-trained on COCO and frozen. The module and attribute names below follow
``mmdet/models/backbones/csp_darknet.py`` and ``mmdet/models/layers/csp_layer.py`` exactly (see
``docs/model.md`` §2), so that ``CSPDarknet(...).state_dict()`` has the keys of an mmdet YOLOX checkpoint with the
``backbone.`` prefix stripped (``stem.conv.conv.weight``, ``stage2.1.blocks.0.conv2.bn.running_mean``, ...).

Shapes: (B, 3, H, W) -> C3, C4, C5 = (B, 128, H/8, W/8), (B, 256, H/16, W/16), (B, 512, H/32, W/32) for YOLOX-S.
Every stride-2 conv has kernel 3 and padding 1, so a side of length L becomes ``ceil(L / 2)``; feature maps are
``ceil(H / s)`` for inputs that are not multiples of 32.

Initialisation: mmdet initialises every Conv2d with Kaiming-uniform (a=sqrt(5), fan_in, leaky_relu), which is
PyTorch's default Conv2d init, so the modules here keep the PyTorch defaults.

Not ported: ``use_depthwise`` (different keys), ``frozen_stages`` and ``norm_eval`` (use
:func:`lxl.image.pretrained.freeze` on the whole module instead).
"""

import torch
from torch import Tensor, nn

BN_MOMENTUM = 0.03
"""BatchNorm momentum of every YOLOX ConvModule (mmdet ``norm_cfg=dict(type='BN', momentum=0.03, eps=0.001)``)."""
BN_EPS = 0.001
"""BatchNorm epsilon of every YOLOX ConvModule."""


class ConvModule(nn.Module):
    """Conv2d (no bias) -> BatchNorm2d -> SiLU, as mmcv's ``ConvModule`` with YOLOX's norm and Swish activation.

    The attribute names ``conv`` and ``bn`` are the checkpoint's (``<name>.conv.weight``, ``<name>.bn.running_var``).

    Args:
        in_channels: C_in.
        out_channels: C_out.
        kernel_size: square kernel size k.
        stride: convolution stride.
        padding: zero padding; defaults to ``k // 2`` ("same" for stride 1).
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 1, stride: int = 1,
                 padding: int | None = None) -> None:
        super().__init__()
        if padding is None:
            padding = kernel_size // 2
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(out_channels, eps=BN_EPS, momentum=BN_MOMENTUM)
        self.act = nn.SiLU(inplace=True)  # Swish x * sigmoid(x); no parameters, so not in the state dict

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, H, W) -> (B, C_out, H', W'), H' = floor((H + 2p - k) / stride) + 1."""
        return self.act(self.bn(self.conv(x)))


class Focus(nn.Module):
    """Space-to-depth stem: (B, C, H, W) -> (B, 4C, H/2, W/2) -> ConvModule(4C -> C_out, k).

    The four 2x2 sub-grids are stacked in mmdet's channel order: top-left ``x[..., ::2, ::2]``, bottom-left
    ``x[..., 1::2, ::2]``, top-right ``x[..., ::2, 1::2]``, bottom-right ``x[..., 1::2, 1::2]``. The order matters
    for pre-trained weights: the stem kernel's input channels are laid out [TL(C), BL(C), TR(C), BR(C)].

    Args:
        in_channels: C (3 for images).
        out_channels: C_out.
        kernel_size: kernel of the conv after the space-to-depth (3 in YOLOX), stride 1, "same" padding.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 1) -> None:
        super().__init__()
        self.conv = ConvModule(in_channels * 4, out_channels, kernel_size, stride=1, padding=(kernel_size - 1) // 2)

    @staticmethod
    def space_to_depth(x: Tensor) -> Tensor:
        """(B, C, H, W) -> (B, 4C, ceil(H/2), ceil(W/2)) in the order [TL, BL, TR, BR]; H and W must be even."""
        top_left = x[..., ::2, ::2]
        bot_left = x[..., 1::2, ::2]
        top_right = x[..., ::2, 1::2]
        bot_right = x[..., 1::2, 1::2]
        return torch.cat((top_left, bot_left, top_right, bot_right), dim=1)  # 4 x (B,C,H/2,W/2) -> (B,4C,H/2,W/2)

    def forward(self, x: Tensor) -> Tensor:
        """(B, C, H, W) -> (B, C_out, H/2, W/2); H and W must be even."""
        if x.shape[-2] % 2 or x.shape[-1] % 2:
            raise ValueError(f"Focus: image height and width must be even, got {tuple(x.shape[-2:])}")
        return self.conv(self.space_to_depth(x))


class SPPBottleneck(nn.Module):
    """Spatial pyramid pooling: 1x1 conv to C_in/2, max-pools (stride 1, "same") concatenated, 1x1 conv to C_out.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        kernel_sizes: max-pool kernels (YOLOX: 5, 9, 13).
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_sizes: tuple[int, ...] = (5, 9, 13)) -> None:
        super().__init__()
        mid = in_channels // 2
        self.conv1 = ConvModule(in_channels, mid, 1)
        self.poolings = nn.ModuleList(nn.MaxPool2d(k, stride=1, padding=k // 2) for k in kernel_sizes)
        self.conv2 = ConvModule(mid * (len(kernel_sizes) + 1), out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, h, w) -> (B, C_out, h, w)."""
        x = self.conv1(x)
        x = torch.cat([x] + [pool(x) for pool in self.poolings], dim=1)  # (B, mid * (1 + #kernels), h, w)
        return self.conv2(x)


class DarknetBottleneck(nn.Module):
    """1x1 conv -> 3x3 conv, plus an identity shortcut when ``add_identity`` and C_in == C_out.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        expansion: hidden width = ``int(C_out * expansion)`` (1.0 inside a CSPLayer).
        add_identity: add the input to the output (used only when C_in == C_out, as in mmdet).
    """

    def __init__(self, in_channels: int, out_channels: int, expansion: float = 0.5, add_identity: bool = True) -> None:
        super().__init__()
        hidden = int(out_channels * expansion)
        self.conv1 = ConvModule(in_channels, hidden, 1)
        self.conv2 = ConvModule(hidden, out_channels, 3, stride=1, padding=1)
        self.add_identity = add_identity and in_channels == out_channels

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, h, w) -> (B, C_out, h, w)."""
        out = self.conv2(self.conv1(x))
        return out + x if self.add_identity else out


class CSPLayer(nn.Module):
    """Cross Stage Partial layer: ``final_conv(cat(blocks(main_conv(x)), short_conv(x)))``.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        expand_ratio: mid width = ``int(C_out * expand_ratio)``.
        num_blocks: number of DarknetBottlenecks (expansion 1.0) on the main path.
        add_identity: shortcut inside each bottleneck (True in the backbone except stage 4, False in the PAFPN).
    """

    def __init__(self, in_channels: int, out_channels: int, expand_ratio: float = 0.5, num_blocks: int = 1,
                 add_identity: bool = True) -> None:
        super().__init__()
        mid = int(out_channels * expand_ratio)
        self.main_conv = ConvModule(in_channels, mid, 1)
        self.short_conv = ConvModule(in_channels, mid, 1)
        self.final_conv = ConvModule(2 * mid, out_channels, 1)
        self.blocks = nn.Sequential(
            *(DarknetBottleneck(mid, mid, expansion=1.0, add_identity=add_identity) for _ in range(num_blocks))
        )

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, h, w) -> (B, C_out, h, w)."""
        x_short = self.short_conv(x)
        x_main = self.blocks(self.main_conv(x))
        return self.final_conv(torch.cat((x_main, x_short), dim=1))  # (B, 2 * mid, h, w): main first, then short


# Per stage: in_channels, out_channels, num_blocks, add_identity, use_spp (before widen / deepen).
ARCH_SETTINGS: dict[str, tuple[tuple[int, int, int, bool, bool], ...]] = {
    "P5": ((64, 128, 3, True, False), (128, 256, 9, True, False), (256, 512, 9, True, False),
           (512, 1024, 3, False, True)),
    "P6": ((64, 128, 3, True, False), (128, 256, 9, True, False), (256, 512, 9, True, False),
           (512, 768, 3, True, False), (768, 1024, 3, False, True)),
}
"""mmdet ``CSPDarknet.arch_settings``."""


class CSPDarknet(nn.Module):
    """YOLOX CSPDarknet backbone: Focus stem, then stages of [stride-2 conv, (SPP), CSPLayer].

    Layer ``i`` of ``layers = ("stem", "stage1", ..., "stage4")`` has stride ``2 ** (i + 1)``; with
    ``out_indices=(2, 3, 4)`` the outputs are at strides 8, 16 and 32. YOLOX-S (``deepen_factor=0.33``,
    ``widen_factor=0.5``, set in ``conf/image/yolox_s.yaml``) gives 128, 256 and 512 channels; the "small" preset
    ``widen_factor=0.125`` gives 32, 64 and 128.

    Args:
        deepen_factor: multiplies the number of bottlenecks per CSPLayer: ``max(round(n * deepen_factor), 1)``.
        widen_factor: multiplies every width: ``int(c * widen_factor)``.
        out_indices: indices into ``layers`` of the returned maps.
        arch: ``"P5"`` (4 stages, YOLOX) or ``"P6"`` (5 stages).
        spp_kernal_sizes: SPP max-pool kernels (mmdet's spelling of the argument).

    Attributes:
        layers: names of the layer attributes in forward order.
        out_channels: channels of each returned map.
        strides: stride of each returned map.
    """

    def __init__(self, deepen_factor: float, widen_factor: float, out_indices: tuple[int, ...] = (2, 3, 4),
                 arch: str = "P5", spp_kernal_sizes: tuple[int, ...] = (5, 9, 13)) -> None:
        super().__init__()
        if arch not in ARCH_SETTINGS:
            raise ValueError(f"CSPDarknet: arch: expected one of {sorted(ARCH_SETTINGS)}, got {arch!r}")
        settings = ARCH_SETTINGS[arch]
        out_indices = tuple(int(i) for i in out_indices)
        if not out_indices or any(i < 0 or i > len(settings) for i in out_indices):
            raise ValueError(f"CSPDarknet: out_indices: expected indices in [0, {len(settings)}], got {out_indices}")
        self.out_indices = out_indices
        stem_channels = int(settings[0][0] * widen_factor)
        self.stem = Focus(3, stem_channels, kernel_size=3)
        self.layers: tuple[str, ...] = ("stem",)
        channels = [stem_channels]
        for i, (c_in, c_out, n, add_identity, use_spp) in enumerate(settings):
            c_in, c_out = int(c_in * widen_factor), int(c_out * widen_factor)
            n = max(round(n * deepen_factor), 1)
            stage: list[nn.Module] = [ConvModule(c_in, c_out, 3, stride=2, padding=1)]
            if use_spp:
                stage.append(SPPBottleneck(c_out, c_out, kernel_sizes=tuple(spp_kernal_sizes)))
            stage.append(CSPLayer(c_out, c_out, num_blocks=n, add_identity=add_identity))
            name = f"stage{i + 1}"
            self.add_module(name, nn.Sequential(*stage))
            self.layers += (name,)
            channels.append(c_out)
        self.out_channels: tuple[int, ...] = tuple(channels[i] for i in out_indices)
        self.strides: tuple[int, ...] = tuple(2 ** (i + 1) for i in out_indices)

    def forward(self, x: Tensor) -> tuple[Tensor, ...]:
        """Image to multi-scale features.

        Args:
            x: (B, 3, H, W) image; H and W even (multiples of 32 keep every level an exact ``H / s``).

        Returns:
            One (B, out_channels[i], ceil(H / strides[i]), ceil(W / strides[i])) map per ``out_indices`` entry.
        """
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"CSPDarknet: expected a (B, 3, H, W) image, got shape {tuple(x.shape)}")
        outs = []
        for i, layer in enumerate(self.children()):  # registration order == self.layers
            x = layer(x)
            if i in self.out_indices:
                outs.append(x)
        return tuple(outs)

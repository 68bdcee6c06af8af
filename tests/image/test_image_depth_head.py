"""DepthHead (per-level 1x1 conv + fp32 softmax over D) and the shared ImageProjection."""

import pytest
import torch

from lxl.image import DepthHead, ImageProjection


def feats(c=16, b=2):
    torch.manual_seed(0)
    return [torch.randn(b, c, 12, 20), torch.randn(b, c, 6, 10), torch.randn(b, c, 3, 5)]


def test_probabilities_sum_to_one_over_depth_and_are_fp32():
    head = DepthHead(16, depth_bins=60, num_levels=3)
    out = head(feats())
    assert [tuple(p.shape) for p in out.probs] == [(2, 60, 12, 20), (2, 60, 6, 10), (2, 60, 3, 5)]
    probs_, logits_ = out  # unpacks as (probs, logits)
    assert probs_ is out.probs and logits_ is out.logits
    for logits, probs in zip(out.logits, out.probs):
        assert probs.dtype == torch.float32 and logits.dtype == torch.float32
        assert torch.allclose(probs.sum(dim=1), torch.ones(()), atol=1e-6)
        assert torch.allclose(probs, torch.softmax(logits, dim=1))


def test_softmax_stays_fp32_under_autocast():
    head = DepthHead(16, depth_bins=60, num_levels=3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = head(feats())
    for probs in out.probs:
        assert probs.dtype == torch.float32
        assert torch.allclose(probs.sum(dim=1), torch.ones(()), atol=1e-5)


def test_one_conv_per_level_matches_a_literal_conv():
    head = DepthHead(16, depth_bins=8, num_levels=3)
    x = feats()
    assert len(head.convs) == 3 and head.convs[0] is not head.convs[1]
    for conv, xi, logits in zip(head.convs, x, head(x).logits):
        bias = conv.bias.view(1, -1, 1, 1)  # (D,) -> (1, D, 1, 1)
        literal = torch.einsum("dc,bchw->bdhw", conv.weight[:, :, 0, 0], xi) + bias
        assert torch.allclose(logits, literal, atol=1e-5)
    with pytest.raises(ValueError, match="expected 3 levels"):
        head(x[:2])


def test_projection_is_one_shared_conv():
    proj = ImageProjection(16, 24)
    assert sum(p.numel() for p in proj.parameters()) == 16 * 24 + 24
    x = feats()
    outs = proj(x)
    assert [tuple(o.shape) for o in outs] == [(2, 24, 12, 20), (2, 24, 6, 10), (2, 24, 3, 5)]
    for xi, oi in zip(x, outs):
        assert torch.allclose(oi, proj.proj(xi))

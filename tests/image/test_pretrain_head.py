"""The 2-D head of lxl-pretrain: targets, decoding (a perfect prediction decodes to its boxes), NMS, the loss."""

import logging
import math

import pytest
import torch

from lxl.image import ImageEncoder
from lxl.image.pretrain_head import CenterNet2DHead, box_iou, nms
from lxl.image.pretrained import PRETRAIN

STRIDES = (8, 16, 32)
SHAPES = [(40, 64), (20, 32), (10, 16)]  # a 320 x 512 input


def head() -> CenterNet2DHead:
    torch.manual_seed(0)
    return CenterNet2DHead(16, 3, 16, STRIDES, min_overlap=0.7)


BOXES = [torch.tensor([[100.0, 60.0, 180.0, 140.0], [300.5, 200.25, 310.5, 230.75], [10.0, 10.0, 13.0, 14.0]]),
         torch.tensor([[0.0, 0.0, 512.0, 320.0]])]
LABELS = [torch.tensor([0, 2, 1]), torch.tensor([1])]


def perfect_predictions(h: CenterNet2DHead):
    """The head's outputs that equal its own targets (heatmap logits of the Gaussian targets)."""
    preds = []
    for hm, size, off, _ in h.targets(BOXES, LABELS, SHAPES):
        p = hm.clamp(1e-6, 1 - 1e-6)
        preds.append(((p / (1 - p)).log(), size, off))
    return preds


def test_targets_put_a_peak_at_each_box_centre_on_the_levels_it_spans():
    t = head().targets(BOXES, LABELS, SHAPES)
    # the 80 x 80 box: centre (140, 100) -> cell (17, 12) at stride 8, (8, 6) at 16, (4, 3) at 32
    for (hm, size, off, mask), s, (cx, cy) in zip(t, STRIDES, [(17, 12), (8, 6), (4, 3)]):
        assert hm[0, 0, cy, cx] == 1 and mask[0, cy, cx]
        assert torch.allclose(size[0, :, cy, cx], torch.tensor([math.log(80 / s)] * 2))
        assert torch.allclose(off[0, :, cy, cx], torch.tensor([140 / s - cx, 100 / s - cy]))
    # the 10 x 30.5 box spans a cell at strides 8 and 16, not 32; the 3 x 4 box none
    assert [int(m[0].sum()) for *_, m in t] == [2, 2, 1]
    assert [int((hm[0, 1] == 1).sum()) for hm, *_ in t] == [0, 0, 0]
    assert [int(m[1].sum()) for *_, m in t] == [1, 1, 1]


def test_a_perfect_prediction_decodes_to_the_boxes():
    h = head()
    dets = h.decode(perfect_predictions(h), top_k=20, nms_iou=0.6, max_per_image=10, score_threshold=0.5)
    for det, boxes, labels in zip(dets, BOXES, LABELS):
        big = (boxes[:, 2:] - boxes[:, :2]).max(1).values >= 8  # the 3 x 4 box is no target at any level
        assert len(det.boxes) == int(big.sum())  # one per box: the levels' copies merged by NMS
        iou = box_iou(det.boxes, boxes[big])
        assert torch.allclose(iou.max(1).values, torch.ones(len(det.boxes)), atol=1e-5)
        assert sorted(det.labels.tolist()) == sorted(labels[big].tolist())
        assert (det.scores > 0.99).all()


def test_the_loss_is_small_for_a_perfect_prediction_and_large_for_a_random_one():
    h = head()
    good = h.loss(perfect_predictions(h), BOXES, LABELS)
    levels = [torch.randn(2, 16, *s) for s in SHAPES]
    bad = h.loss(h(levels), BOXES, LABELS)
    # the focal loss of soft Gaussian targets is not 0 even for their own values, but far below a random head's
    assert good["size"] == 0 and good["offset"] == 0 and good["heatmap"] < 0.1 * bad["heatmap"]
    assert bad["size"] > 0.1 and bad["offset"] > 0.1 and set(bad) == {"loss", "heatmap", "size", "offset"}
    bad["loss"].backward()
    assert all(p.grad is not None for p in h.parameters())


def test_nms_keeps_the_best_of_overlapping_boxes_of_a_class_only():
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 1, 10, 10], [0, 0, 10, 10], [50, 50, 60, 60]])
    scores = torch.tensor([0.9, 0.95, 0.5, 0.3])
    labels = torch.tensor([0, 0, 1, 0])
    assert nms(boxes, scores, labels, 0.5).tolist() == [1, 2, 3]
    assert nms(boxes, scores, labels, 0.9).tolist() == [1, 0, 2, 3]


def test_the_encoder_with_an_unresolved_pretrain_checkpoint_says_its_weights_are_random(caplog):
    kw = dict(deepen_factor=0.33, widen_factor=0.125, neck_channels=16, num_csp_blocks=1, channels=16)
    with caplog.at_level(logging.WARNING, logger="lxl.image.encoder"):
        enc = ImageEncoder(**kw, checkpoint=PRETRAIN, freeze="auto", norm_eval=True)
    assert enc.pending_checkpoint and enc.frozen and enc.load_report is None
    assert "RANDOM" in caplog.text and "lxl.harness.pretrain.build_model" in caplog.text
    assert not any(p.requires_grad for p in enc.backbone.parameters())
    assert not ImageEncoder(**kw, checkpoint=None, freeze="auto", norm_eval=False).pending_checkpoint


@pytest.mark.parametrize("bad", [2, 4])
def test_the_head_needs_one_stride_per_level(bad):
    with pytest.raises(ValueError, match="levels for strides"):
        head()([torch.zeros(1, 16, 4, 4)] * bad)

"""The detector end to end: shapes at every stage, gradients, frozen parts, BEV flip."""

import pytest
import torch

from lxl.api import build_model, compose
from lxl.testing import make_batch
from lxl.view_transform import VIEW_TRANSFORMS


def _grads(model):
    """Parameter name -> it received a gradient (weights: a non-zero one; a bias's L1 terms may cancel)."""
    return {n: p.grad is not None and (p.dim() == 1 or bool(p.grad.abs().sum() > 0))
            for n, p in model.named_parameters() if p.requires_grad}


@pytest.mark.slow
def test_paper_preset_batch1_shapes_at_every_stage():
    cfg = compose(["experiment=lxl_vod"])
    model = build_model(cfg).eval()
    batch = make_batch(cfg, batch_size=1)
    assert batch.images.shape == (1, 1, 3, 1216, 1952)  # 1936 padded to a multiple of 32
    with torch.no_grad():
        levels = model.camera.encode(batch)
        assert [tuple(f.shape) for f in levels] == [(1, 1, 384, 152, 244), (1, 1, 384, 76, 122), (1, 1, 384, 38, 61)]
        depth, _ = model.camera.predict_depth(levels)
        assert [tuple(d.shape) for d in depth] == [(1, 1, 60, 152, 244), (1, 1, 60, 76, 122), (1, 1, 60, 38, 61)]
        radar_bev = model.radar(batch.points, batch.points_mask)
        assert radar_bev.shape == (1, 384, 160, 160)
        occ = model.occupancy(radar_bev)
        assert occ.shape == (1, 5, 160, 160) and occ.min() >= 0 and occ.max() <= 1
        vt = model.camera(batch, occ)
        assert vt.voxels.shape == (1, 768, 5, 160, 160) and vt.bev.shape == (1, 384, 160, 160)
        fused = model.fusion(vt.bev, radar_bev)
        assert fused.shape == (1, 384, 160, 160)
        outs = model.head(fused)
        assert len(outs) == 3 and outs[0].heatmap.shape == (1, 1, 160, 160) and outs[0].reg.shape == (1, 2, 160, 160)
        dets = model.head.predict(outs)
    assert dets[0].boxes.shape[1] == 7 and len(dets[0]) <= 3 * 83


@pytest.mark.parametrize("vt", VIEW_TRANSFORMS.names())
def test_every_trainable_module_gets_a_gradient(vt):
    cfg = compose(["experiment=smoke", f"view_transform={vt}"])
    model = build_model(cfg).train()
    losses = model.loss(make_batch(cfg, batch_size=2))
    losses["loss"].backward()
    grads = _grads(model)
    missing = [n for n, ok in grads.items() if not ok]
    assert not missing, missing
    # the height-compression convs are registered modules (the authors' were a plain list) and train
    if model.camera.view_transform.compress is None:
        return  # a plugin that outputs its BEV directly
    names = dict(model.named_parameters())
    hc = [n for n in names if n.startswith("camera.view_transform.compress.convs.")]
    assert len(hc) == 4 * cfg.view_transform.num_convs  # per conv: its weight and bias, BN weight and bias
    assert any(k.startswith("camera.view_transform.compress.convs.0.weight") for k in model.state_dict())


def test_frozen_pretrained_backbone_gets_no_gradient(tmp_path):
    cfg = compose(["experiment=smoke"])
    fresh = build_model(cfg)
    enc = fresh.camera.encoder
    sd = {f"backbone.{k}": v for k, v in enc.backbone.state_dict().items()}
    sd.update({f"neck.{k}": v for k, v in enc.neck.state_dict().items()})
    sd["bbox_head.multi_level_cls_convs.0.0.conv.weight"] = torch.zeros(1)
    torch.save({"meta": {}, "state_dict": sd}, tmp_path / "yolox.pth")
    cfg.image.checkpoint = str(tmp_path / "yolox.pth")
    model = build_model(cfg).train()
    prefixes = ("camera.encoder.backbone", "camera.encoder.neck")
    frozen = [n for n, p in model.named_parameters() if n.startswith(prefixes)]
    assert frozen and all(not p.requires_grad for n, p in model.named_parameters() if n in frozen)
    for k, v in enc.backbone.state_dict().items():
        torch.testing.assert_close(model.camera.encoder.backbone.state_dict()[k], v)
    model.loss(make_batch(cfg, batch_size=2))["loss"].backward()
    grads = _grads(model)
    assert all(grads.values()) and not any(n in grads for n in frozen)
    assert model.camera.encoder.proj.proj.weight.grad is not None  # the projection stays trainable


def test_lxl_r_has_no_camera_and_trains():
    cfg = compose(["experiment=smoke", "model=lxl_r"])
    model = build_model(cfg)
    assert model.camera is None and model.fusion is None and model.occupancy is None
    batch = make_batch(cfg, batch_size=2)
    assert batch.images is None
    model.loss(batch)["loss"].backward()
    assert all(_grads(model).values())


def test_bev_flip_mirrors_maps_and_boxes_consistently():
    cfg = compose(["experiment=smoke"])
    model = build_model(cfg).eval()
    batch = make_batch(cfg, batch_size=2, seed=3)
    flip = torch.tensor([True, False])
    with torch.no_grad():
        plain, gt0 = model.features(batch)
        flipped, gt1 = model.features(batch, flip)
    torch.testing.assert_close(flipped.radar_bev[0], plain.radar_bev[0].flip(-2))
    torch.testing.assert_close(flipped.image_bev[0], plain.image_bev[0].flip(-2))
    torch.testing.assert_close(flipped.radar_bev[1], plain.radar_bev[1])
    torch.testing.assert_close(gt1[0, :, 1], -gt0[0, :, 1])
    torch.testing.assert_close(gt1[1], gt0[1])
    # a flipped box lands on the mirrored BEV row
    from lxl.api import build_grid

    grid = build_grid(cfg)
    iy0 = grid.bev_index(gt0[0, :, :2])[:, 1]
    iy1 = grid.bev_index(gt1[0, :, :2])[:, 1]
    assert torch.all((iy0 + iy1 == grid.ny - 1) | (gt0[0, :, 1].abs() < 1e-6))


def test_loss_and_predict_api():
    cfg = compose(["experiment=smoke"])
    model = build_model(cfg)
    losses = model.loss(make_batch(cfg, batch_size=2))
    assert "loss" in losses and all(v.dim() == 0 for v in losses.values())
    assert {"head/Car.heatmap", "head/Pedestrian.bbox", "head/Cyclist.heatmap"} <= set(losses)
    dets = model.eval().predict(make_batch(cfg, batch_size=2))
    assert len(dets) == 2 and dets[0].class_names == ("Car", "Pedestrian", "Cyclist")
    assert set(dets[0].names) <= {"Car", "Pedestrian", "Cyclist"}

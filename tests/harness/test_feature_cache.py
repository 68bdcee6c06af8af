"""``lxl.harness.feature_cache``: frozen neck outputs computed once, read back within the storage precision, one
writer when jobs start together, never a half-written entry, and training with the cache takes the same losses as
without it."""

import multiprocessing as mp
import os
import stat

import numpy as np
import pytest
import torch

from lxl.api import compose
from lxl.build import build_model
from lxl.errors import ConfigError
from lxl.harness.feature_cache import FeatureCache, cache_description, cache_key, neck_outputs
from lxl.harness.pretrain import state_dict_of
from lxl.testing import make_batch

# fp16 keeps 11 significant bits: |stored - exact| <= 2^-11 |exact| (+ the subnormal floor); bf16 8 bits
STORAGE_RTOL = {"fp16": 2.0**-11, "bf16": 2.0**-8}


def _checkpoint(tmp_path, seed=0):
    """An mmdet-format YOLOX checkpoint of a randomly initialised encoder of ``cfg``'s sizes (backbone.*, neck.*)."""
    torch.manual_seed(seed)
    model = build_model(compose(["experiment=smoke", "image.checkpoint=null"]))
    path = tmp_path / f"yolox_{seed}.pth"
    torch.save({"meta": {"test": True}, "state_dict": state_dict_of(model.camera.encoder)}, path)
    return path


def _cfg(tmp_path, ckpt, *extra):
    return compose(["experiment=smoke", f"image.checkpoint={ckpt}", "image.freeze=true", "image.norm_eval=true",
                    f"paths.data_dir={tmp_path / 'data'}", "dataset.synth.frames=6", *extra])


def _batches(cfg, n=3):
    return [make_batch(cfg, batch_size=2, seed=i) for i in range(n)]


def _renamed(batches):
    """Give the fake batches distinct frame ids (make_batch numbers frames from 0 in every batch)."""
    out = []
    for k, b in enumerate(batches):
        ids = tuple(f"{k}{fid}" for fid in b.frame_ids)
        out.append(type(b)(**{**b.__dict__, "frame_ids": ids}))
    return out


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fc")
    ckpt = _checkpoint(tmp)
    cfg = _cfg(tmp, ckpt)
    model = build_model(cfg)
    batches = _renamed(_batches(cfg))
    ids = [f for b in batches for f in b.frame_ids]
    return tmp, cfg, model, batches, ids


@pytest.mark.parametrize("storage", ["fp16", "bf16"])
def test_cached_neck_outputs_equal_the_encoder_within_the_storage_precision(setup, storage):
    tmp, cfg, model, batches, ids = setup
    enc = model.camera.encoder
    cache = FeatureCache.ensure(cfg, enc, lambda: batches, ids, tmp / "cache", storage)
    assert len(cache) == len(ids)
    for b in batches:
        exact = neck_outputs(enc, b, cfg.dataset.image_mean, cfg.dataset.image_std)
        got = cache.get(b.frame_ids)
        assert len(got) == len(exact) == len(enc.strides)
        for g, e in zip(got, exact):
            assert g.shape == e.shape and g.dtype == torch.float32
            err = (g - e).abs()
            assert (err <= STORAGE_RTOL[storage] * e.abs() + 1e-7).all(), float(err.max())
            assert err.max() > 0  # really stored at lower precision (not a copy of the fp32 tensor)
    att = cache.attach(batches[0])
    assert att.neck_feats[0].shape[:2] == (2, 1) and att.frame_ids == batches[0].frame_ids


def test_model_output_from_cached_features_matches_the_image_path(setup):
    """The detector fed cached neck outputs gives the same BEV maps as from the images (fp16 rounding only)."""
    tmp, cfg, model, batches, ids = setup
    cache = FeatureCache.ensure(cfg, model.camera.encoder, lambda: batches, ids, tmp / "cache", "fp16")
    model.eval()
    torch.manual_seed(0)
    with torch.no_grad():
        ref = model.camera.encode(batches[1])
        got = model.camera.encode(cache.attach(batches[1]))
    for r, g in zip(ref, got):
        assert r.shape == g.shape
        torch.testing.assert_close(g, r, rtol=2e-3, atol=2e-3)


def test_a_batch_of_cached_features_needs_no_images(setup):
    """Training reads no image when the features are cached: the lift's padded image shape then comes from the
    first level (its cells x its stride), and the image BEV is the one computed with the images in the batch."""
    import dataclasses

    tmp, cfg, model, batches, ids = setup
    cache = FeatureCache.ensure(cfg, model.camera.encoder, lambda: batches, ids, tmp / "cache", "fp16")
    model.eval()
    with_images = cache.attach(batches[1])
    without = dataclasses.replace(with_images, images=None)
    levels = model.camera.encode(without)
    assert model.camera.image_shape(without, levels) == tuple(batches[1].images.shape[-2:])
    with torch.no_grad():
        a = model.features(with_images)[0]
        b = model.features(without)[0]
    torch.testing.assert_close(b.bev, a.bev, rtol=0, atol=0)


def test_an_entry_is_computed_once_and_its_key_follows_what_the_features_depend_on(setup):
    tmp, cfg, model, batches, ids = setup
    calls = []

    def counted():
        calls.append(1)
        return batches

    root = tmp / "once"
    a = FeatureCache.ensure(cfg, model.camera.encoder, counted, ids, root, "fp16")
    b = FeatureCache.ensure(cfg, model.camera.encoder, counted, ids, root, "fp16")
    assert calls == [1] and a.folder == b.folder
    assert sorted(p.name for p in (root / "features").iterdir() if not p.name.endswith(".lock")) == [a.folder.name]
    base = cache_key(cache_description(cfg, "fp16", sorted(ids)))
    other_ckpt = _checkpoint(tmp, seed=1)
    assert cache_key(cache_description(_cfg(tmp, other_ckpt), "fp16", sorted(ids))) != base
    assert cache_key(cache_description(_cfg(tmp, cfg.image.checkpoint, "dataset.image_scale=0.5"), "fp16",
                                       sorted(ids))) != base
    assert cache_key(cache_description(cfg, "bf16", sorted(ids))) != base
    assert cache_key(cache_description(cfg, "fp16", sorted(ids)[:-1])) != base


def test_files_follow_the_umask(setup):
    tmp, cfg, model, batches, ids = setup
    old = os.umask(0o027)
    try:
        c = FeatureCache.ensure(cfg, model.camera.encoder, lambda: batches, ids, tmp / "umask", "fp16")
    finally:
        os.umask(old)
    for p in [c.folder, *c.folder.iterdir()]:
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode & 0o027 == 0, (p, oct(mode))


def test_a_killed_writer_leaves_no_entry_and_the_next_writer_completes_it(setup):
    tmp, cfg, model, batches, ids = setup
    root = tmp / "killed"

    def dies():
        yield batches[0]
        raise KeyboardInterrupt  # killed half-way

    with pytest.raises(KeyboardInterrupt):
        FeatureCache.ensure(cfg, model.camera.encoder, dies, ids, root, "fp16")
    assert [p for p in (root / "features").iterdir() if not p.name.endswith(".lock")] == []
    stale = root / "features" / (cache_key(cache_description(cfg, "fp16", sorted(ids))) + ".tmp-99999")
    stale.mkdir()  # what a SIGKILLed writer leaves
    c = FeatureCache.ensure(cfg, model.camera.encoder, lambda: batches, ids, root, "fp16")
    assert not stale.exists() and len(c) == len(ids)


def test_missing_frames_are_an_error_not_zeros(setup):
    tmp, cfg, model, batches, ids = setup
    with pytest.raises(ValueError, match="were not computed"):
        FeatureCache.ensure(cfg, model.camera.encoder, lambda: batches[:1], ids, tmp / "missing", "fp16")
    c = FeatureCache.ensure(cfg, model.camera.encoder, lambda: batches, ids, tmp / "missing", "fp16")
    with pytest.raises(KeyError, match="not cached"):
        c.get(["nope"])


def _ensure_in_child(args):
    tmp, ckpt, ids, root, marker = args
    cfg = _cfg(tmp, ckpt)
    model = build_model(cfg)
    batches = _renamed(_batches(cfg))

    def computed():
        with open(marker, "a") as f:
            f.write(f"{os.getpid()}\n")
        return batches

    c = FeatureCache.ensure(cfg, model.camera.encoder, computed, ids, root, "fp16")
    return str(c.folder), float(c.get(ids[:1])[0].sum())


def test_jobs_starting_together_compute_the_entry_once(setup):
    tmp, cfg, model, batches, ids = setup
    marker = tmp / "computed_by.txt"
    args = (tmp, cfg.image.checkpoint, ids, tmp / "parallel", marker)
    with mp.get_context("spawn").Pool(2) as pool:
        results = pool.map(_ensure_in_child, [args, args])
    assert len(marker.read_text().split()) == 1  # one writer
    assert results[0] == results[1]


def test_config_errors_name_the_key(tmp_path):
    ckpt = _checkpoint(tmp_path)
    cfg = _cfg(tmp_path, ckpt, "image.norm_eval=false")
    with pytest.raises(ConfigError, match="image.norm_eval"):
        FeatureCache.ensure(cfg, build_model(cfg).camera.encoder, lambda: [], ["0"], tmp_path, "fp16")
    cfg = compose(["experiment=smoke", "image.checkpoint=null", "image.freeze=true"])
    with pytest.raises(ConfigError, match="image.checkpoint"):
        FeatureCache.ensure(cfg, build_model(cfg).camera.encoder, lambda: [], ["0"], tmp_path, "fp16")
    cfg = _cfg(tmp_path, ckpt)
    with pytest.raises(ConfigError, match="trainer.feature_cache"):
        FeatureCache.ensure(cfg, build_model(cfg).camera.encoder, lambda: [], ["0"], tmp_path, "int8")
    with pytest.raises(ConfigError, match="trainer.feature_cache"):
        FeatureCache.ensure(cfg, None, lambda: [], ["0"], tmp_path, "fp16")


def test_bf16_bits_round_trip_exactly():
    from lxl.harness.feature_cache import _from_storage, _to_storage

    x = torch.randn(1000, dtype=torch.float64).float() * 100
    b = x.to(torch.bfloat16).float()
    assert torch.equal(_from_storage(_to_storage(x, "bf16"), "bf16"), b)
    assert np.array_equal(_from_storage(_to_storage(x, "fp16"), "fp16").numpy(), x.half().float().numpy())


class _Recorder:
    """A tracker that keeps the logged training losses."""

    run_id = None

    def __init__(self):
        self.losses = []

    def log_metrics(self, metrics, step=None):
        if "train/loss" in metrics:
            self.losses.append(metrics["train/loss"])

    def __getattr__(self, name):  # every other tracker call: nothing
        return lambda *a, **k: None


def _train_losses(tmp_path, ckpt, cache):
    from lxl.harness.runtime import DistInfo
    from lxl.harness.trainer import Trainer

    cfg = _cfg(tmp_path, ckpt, f"trainer.feature_cache={cache}", "trainer.log_every=1", "trainer.max_steps=4",
               f"paths.cache_dir={tmp_path / 'cache'}", "seed=3")
    rec = _Recorder()
    tr = Trainer(cfg, tmp_path / f"run_{cache}", rec, DistInfo())
    tr.setup()
    assert (tr.features is not None) == (cache != "null")
    epoch = 0
    while len(rec.losses) < 4:  # a few frames: 2 steps per epoch
        tr.train_epoch(epoch)
        tr.state.step_in_epoch, epoch = 0, epoch + 1
    # with the cache, validation decodes no image either; the frames visualise draws still come with theirs
    assert (next(iter(tr.val_loader())).images is None) == (cache != "null")
    assert tr.val_set[0].image is not None
    return rec.losses[:4], tr.validate()[0]


def test_training_with_the_cache_takes_the_same_losses_as_without(tmp_path):
    """Same seed, same data order and flips: the per-step losses of 4 smoke-preset steps with fp16-cached neck
    outputs equal the uncached ones: the first, before any optimiser step, within fp16's rounding of each feature
    (2^-11 relative), the next three within 5e-3 relative (AdamW's first updates are about lr x sign(gradient), so
    a gradient component near zero that the rounding flips moves a weight by a whole lr step: measured 2.5e-7,
    6.6e-7, 2.9e-4, 1.5e-3 on an AVX512 EPYC, under 1e-3 for all four on the earlier CPUs); the validation metrics
    (the same cache serves the val loader) agree to 0.5 AP points."""
    ckpt = _checkpoint(tmp_path)
    plain, m_plain = _train_losses(tmp_path, ckpt, "null")
    cached, m_cached = _train_losses(tmp_path, ckpt, "fp16")
    assert len(plain) == len(cached) == 4
    np.testing.assert_allclose(cached[0], plain[0], rtol=2.0 ** -11)
    np.testing.assert_allclose(cached[1:], plain[1:], rtol=5e-3)
    assert plain != cached  # the cached run really read fp16 features
    from lxl.eval.metric_names import primary_score

    assert abs(primary_score(m_plain, "vod") - primary_score(m_cached, "vod")) <= 0.5
    assert list((tmp_path / "cache" / "features").glob("*/meta.json"))

"""Loading fake mmdet YOLOX checkpoint files: key selection, strictness and error messages."""

import logging

import pytest
import torch

from lxl.image import YOLOXPAFPN, CheckpointError, CSPDarknet, load_yolox_checkpoint

SMALL = {"deepen_factor": 0.33, "widen_factor": 0.125}


def small_modules() -> tuple[CSPDarknet, YOLOXPAFPN]:
    backbone = CSPDarknet(**SMALL)
    return backbone, YOLOXPAFPN(backbone.out_channels, 32, num_csp_blocks=1)


def random_state(module: torch.nn.Module, prefix: str, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Random tensors with the module's keys, shapes and dtypes (BN var positive, counters integer)."""
    out = {}
    for k, v in module.state_dict().items():
        if v.dtype == torch.long:
            out[prefix + k] = torch.randint(0, 1000, v.shape, generator=gen)
        else:
            out[prefix + k] = torch.rand(v.shape, generator=gen) + 0.5
    return out


def fake_mmdet_state(gen: torch.Generator) -> dict[str, torch.Tensor]:
    """backbone.* + neck.* weights, EMA copies (ema_<key with . -> _>), and some bbox_head.* keys."""
    backbone, neck = small_modules()
    state = {**random_state(backbone, "backbone.", gen), **random_state(neck, "neck.", gen)}
    ema = {"ema_" + k.replace(".", "_"): torch.full_like(v, -7) for k, v in state.items()}
    head = {"bbox_head.multi_level_conv_cls.0.weight": torch.randn(80, 32, 1, 1, generator=gen),
            "bbox_head.multi_level_conv_cls.0.bias": torch.randn(80, generator=gen)}
    return {**state, **ema, **head}


def write_checkpoint(path, state, wrap: bool = True):
    meta = {"epoch": 300, "iter": 1_000, "mmdet_version": "2.19.0", "CLASSES": ("person", "bicycle"),
            "config": "model = dict(type='YOLOX')"}
    torch.save({"meta": meta, "state_dict": state, "optimizer": {"state": {}, "param_groups": [{"lr": 0.01}]}}
               if wrap else state, path)
    return path


@pytest.fixture
def state():
    return fake_mmdet_state(torch.Generator().manual_seed(0))


@pytest.mark.parametrize("wrap", [True, False], ids=["mmdet_dict", "bare_state_dict"])
def test_loads_backbone_and_neck_and_skips_the_rest(tmp_path, state, wrap, caplog):
    path = write_checkpoint(tmp_path / "yolox_fake.pth", state, wrap)
    backbone, neck = small_modules()
    with caplog.at_level(logging.INFO, logger="lxl.image.pretrained"):
        report = load_yolox_checkpoint(backbone, neck, path)
    for prefix, module in (("backbone.", backbone), ("neck.", neck)):
        own = module.state_dict()
        for k, v in own.items():
            assert torch.equal(v, state[prefix + k]), k  # the real weights, not the -7 EMA copies
    n_b, n_n = len(backbone.state_dict()), len(neck.state_dict())
    assert report.ok and report.loaded == {"backbone.": n_b, "neck.": n_n}
    assert report.skipped == {"ema": n_b + n_n, "bbox_head": 2, "unused": 0, "other": 0}
    assert str(path) in caplog.text and f"{n_b + n_n} ema" in caplog.text


def test_neck_none_loads_backbone_only(tmp_path, state):
    path = write_checkpoint(tmp_path / "yolox_fake.pth", state)
    backbone, neck = small_modules()
    before = {k: v.clone() for k, v in neck.state_dict().items()}
    report = load_yolox_checkpoint(backbone, None, path)
    assert report.loaded["neck."] == 0 and report.skipped["unused"] == len(before)
    assert all(torch.equal(v, before[k]) for k, v in neck.state_dict().items())
    assert torch.equal(backbone.stem.conv.conv.weight, state["backbone.stem.conv.conv.weight"])


def test_other_keys_are_listed(tmp_path, state):
    state["data_preprocessor.mean"] = torch.zeros(3)
    report = load_yolox_checkpoint(*small_modules(), write_checkpoint(tmp_path / "c.pth", state))
    assert report.skipped_other == ("data_preprocessor.mean",)
    assert "data_preprocessor.mean" in report.summary()


def broken(state, kind):
    if kind == "missing":
        del state["backbone.stage2.1.blocks.0.conv2.bn.running_mean"]
        return "backbone.stage2.1.blocks.0.conv2.bn.running_mean"
    if kind == "unexpected":
        state["backbone.stage9.0.conv.weight"] = torch.zeros(1)
        return "backbone.stage9.0.conv.weight"
    key = "neck.out_convs.2.conv.weight"
    state[key] = torch.zeros(7, 128, 1, 1)
    return key


@pytest.mark.parametrize("kind", ["missing", "unexpected", "shape"])
def test_mismatch_fails_naming_file_and_key_and_loads_nothing(tmp_path, state, kind):
    key = broken(state, kind)
    path = write_checkpoint(tmp_path / f"bad_{kind}.pth", state)
    backbone, neck = small_modules()
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    with pytest.raises(CheckpointError) as err:
        load_yolox_checkpoint(backbone, neck, path)
    msg = str(err.value)
    assert str(path) in msg and key in msg
    if kind == "shape":
        assert "file [7, 128, 1, 1] vs model [32, 128, 1, 1]" in msg
    assert not err.value.report.ok
    assert all(torch.equal(v, before[k]) for k, v in backbone.state_dict().items())


def test_checkpoint_of_another_model_is_explained(tmp_path):
    path = write_checkpoint(tmp_path / "resnet.pth", {"conv1.weight": torch.zeros(64, 3, 7, 7)})
    with pytest.raises(CheckpointError, match=r"no key starts with backbone\. or neck\.") as err:
        load_yolox_checkpoint(*small_modules(), path)
    assert str(path) in str(err.value)


def test_yolox_s_size_fake_checkpoint_round_trip(tmp_path, yolox_s):
    backbone, neck = yolox_s()
    gen = torch.Generator().manual_seed(1)
    state = {**random_state(backbone, "backbone.", gen), **random_state(neck, "neck.", gen)}
    path = write_checkpoint(tmp_path / "yolox_s_fake.pth", state)
    fresh_b, fresh_n = yolox_s()
    report = load_yolox_checkpoint(fresh_b, fresh_n, path)
    assert report.loaded == {"backbone.": 210, "neck.": 162}
    assert torch.equal(fresh_n.out_convs[2].conv.weight, state["neck.out_convs.2.conv.weight"])


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_yolox_checkpoint(*small_modules(), path)


def test_non_checkpoint_files_name_the_path(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("this is not a checkpoint\n")
    with pytest.raises(CheckpointError, match="notes.txt: file: expected a torch checkpoint"):
        load_yolox_checkpoint(*small_modules(), text)
    listed = tmp_path / "list.pth"
    torch.save([1, 2, 3], listed)
    with pytest.raises(CheckpointError, match="list.pth: state_dict"):
        load_yolox_checkpoint(*small_modules(), listed)
    not_tensors = tmp_path / "numbers.pth"
    torch.save({"state_dict": {"backbone.x": 3}}, not_tensors)
    with pytest.raises(CheckpointError, match="numbers.pth: state_dict: expected only str -> tensor"):
        load_yolox_checkpoint(*small_modules(), not_tensors)

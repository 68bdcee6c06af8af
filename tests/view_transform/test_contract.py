"""Every registered view transform satisfies the plugin contract (lxl.testing.check_view_transform), and the
contract check catches the plugins that break it."""

import pytest
import torch

from lxl.api import compose
from lxl.testing import check_view_transform, plugin_config
from lxl.view_transform import VIEW_TRANSFORMS
from lxl.view_transform.sampling import Sampling

SAMPLING = plugin_config("sampling", num_convs=1)  # the YAML's options of the plugin the broken ones derive from


@pytest.mark.parametrize("name", VIEW_TRANSFORMS.names())
def test_contract(name):
    cfg = compose(["experiment=smoke", f"view_transform={name}"])
    report = check_view_transform(VIEW_TRANSFORMS.get(name), cfg, cfg.view_transform)
    assert report["out_shape"][1] == 6


ASSISTED = [(n, a) for n in VIEW_TRANSFORMS.names() for a in VIEW_TRANSFORMS.get(n).assists if a != "none"]


@pytest.mark.parametrize("name,assist", ASSISTED, ids=[f"{n}-{a}" for n, a in ASSISTED])
def test_contract_with_each_radar_assistance(name, assist):
    """Every cell of the lift x assistance axis keeps the contract; the assistance adds its inputs to ``needs``."""
    cfg = compose(["experiment=smoke", f"view_transform={name}", f"assist={assist}"])
    report = check_view_transform(VIEW_TRANSFORMS.get(name), cfg, cfg.view_transform)
    assert set(report["needs"]) >= {"occupancy": {"radar_occupancy"}, "depth_supervision": {"radar_points"}}[assist]
    assert ("vt/depth" in report["aux_losses"]) == (assist == "depth_supervision")


@pytest.mark.parametrize("assist", ["none", "occupancy"])
def test_contract_of_deformable_attention_with_radar_queries(assist):
    """``query_init: radar`` keeps the contract (with and without the occupancy assistance) and declares the radar BEV,
    which the contract check then requires a gradient to reach."""
    cfg = compose(["experiment=smoke", "view_transform=deformable_attention", "view_transform.query_init=radar",
                   f"assist={assist}"])
    report = check_view_transform(VIEW_TRANSFORMS.get("deformable_attention"), cfg, cfg.view_transform)
    assert "radar_bev" in report["needs"] and report["out_shape"][1] == 6
    assert ("radar_occupancy" in report["needs"]) == (assist == "occupancy")


def test_contract_catches_a_plugin_that_mixes_frames():
    class Mixer(Sampling):
        def forward(self, inp):
            out = super().forward(inp)
            out.bev = out.bev + out.bev.mean(0, keepdim=True)  # leaks frame 1 into frame 0
            return out

    with pytest.raises(AssertionError, match="frame 0 depends on frame 1"):
        check_view_transform(Mixer, plugin_kwargs=SAMPLING)


def test_contract_catches_an_unused_declared_input():
    class Liar(Sampling):
        needs = frozenset({"image_feats", "depth"})

    with pytest.raises(AssertionError, match="declares 'depth' but no gradient reaches it"):
        check_view_transform(Liar, plugin_kwargs=SAMPLING)


def test_contract_catches_implementations_that_disagree():
    class Drift(Sampling):
        def forward(self, inp):
            out = super().forward(inp)
            if self.impl == "literal":
                out.bev = out.bev * (1 + 1e-6)  # an oracle that is not the same numbers
            return out

    with pytest.raises(AssertionError, match="impl 'literal' differs from 'fast'"):
        check_view_transform(Drift, plugin_kwargs=SAMPLING)


def test_contract_catches_a_compress_that_is_not_a_height_compression():
    class Squash(Sampling):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.compress = torch.nn.Identity()

    with pytest.raises(AssertionError, match="`compress` must be a HeightCompression or None"):
        check_view_transform(Squash, plugin_kwargs=SAMPLING)


def test_contract_catches_unknown_and_missing_options():
    misspelt = {**{k: v for k, v in SAMPLING.items() if k != "num_convs"}, "num_conv": 1}
    with pytest.raises(AssertionError, match=r"options \['num_conv'\] are not constructor arguments and \['num_convs"):
        check_view_transform(Sampling, plugin_kwargs=misspelt)

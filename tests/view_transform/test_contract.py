"""Every registered view transform satisfies the plugin contract (lxl.testing.check_view_transform)."""

import pytest
from omegaconf import OmegaConf

from lxl.api import compose
from lxl.testing import check_view_transform
from lxl.view_transform import VIEW_TRANSFORMS


@pytest.mark.parametrize("name", VIEW_TRANSFORMS.names())
def test_contract(name):
    cfg = compose(["experiment=smoke", f"view_transform={name}"])
    kwargs = OmegaConf.to_container(cfg.view_transform, resolve=True)
    kwargs.pop("name")
    report = check_view_transform(VIEW_TRANSFORMS.get(name), cfg, kwargs)
    assert report["out_shape"][1] == 6


def test_contract_catches_a_plugin_that_mixes_frames():
    from lxl.view_transform.sampling import Sampling

    class Mixer(Sampling):
        def forward(self, inp):
            out = super().forward(inp)
            out.bev = out.bev + out.bev.mean(0, keepdim=True)  # leaks frame 1 into frame 0
            return out

    with pytest.raises(AssertionError, match="frame 0 depends on frame 1"):
        check_view_transform(Mixer, plugin_kwargs={"num_convs": 1})


def test_contract_catches_an_unused_declared_input():
    from lxl.view_transform.sampling import Sampling

    class Liar(Sampling):
        needs = frozenset({"image_feats", "depth"})

    with pytest.raises(AssertionError, match="declares 'depth' but no gradient reaches it"):
        check_view_transform(Liar, plugin_kwargs={"num_convs": 1})

"""The typed registry: names, errors, validation."""

import pytest
from torch import nn

from lxl.registry import Registry
from lxl.view_transform import VIEW_TRANSFORMS, ViewTransform


class Base(nn.Module):
    pass


def test_register_get_build_and_names():
    reg = Registry("widget", Base)

    @reg.register("alpha")
    class Alpha(Base):
        def __init__(self, k=1):
            super().__init__()
            self.k = k

    assert reg.get("alpha") is Alpha and Alpha.name == "alpha"
    assert reg.build("alpha", k=3).k == 3 and reg.names() == ["alpha"] and "alpha" in reg
    with pytest.raises(KeyError, match="unknown widget 'beta'; available: alpha"):
        reg.get("beta")


def test_register_rejects_bad_plugins():
    reg = Registry("widget", Base)
    with pytest.raises(TypeError, match="must subclass Base"):
        reg.add("x", nn.Linear)
    with pytest.raises(ValueError, match="short identifier"):
        reg.add("not a name", Base)
    reg.add("a", type("A", (Base,), {}))
    with pytest.raises(ValueError, match="already registered"):
        reg.add("a", type("A2", (Base,), {}))


def test_view_transform_registry_checks_needs():
    class Bad(ViewTransform):
        needs = frozenset({"image_feats", "lidar"})

        def forward(self, inp):
            return None

    with pytest.raises(TypeError, match="drawn from"):
        VIEW_TRANSFORMS.add("bad_needs", Bad)
    assert {"sampling", "depth_sampling", "lxl_occupancy"} <= set(VIEW_TRANSFORMS.names())

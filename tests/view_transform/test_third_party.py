"""A plugin that exists only as an installed distribution's ``lxl.view_transforms`` entry point is found by
name, passes the contract, and is selected from Hydra with its own config folder."""

import sys
import textwrap

import pytest

from lxl.api import build_model, compose
from lxl.testing import check_view_transform, make_batch
from lxl.view_transform import VIEW_TRANSFORMS

PLUGIN = '''
"""A tiny third-party view transform: nearest-level plain sampling with a learnt per-height gain."""
import torch
from torch import nn

from lxl.view_transform import IMAGE_FEATS, HeightCompression, ViewTransform, ViewTransformOutput
from lxl.view_transform.lift import project_voxels, sample_features_literal, to_voxels


class GainSampling(ViewTransform):
    needs = frozenset({IMAGE_FEATS})

    def __init__(self, grid, in_channels, out_channels, strides, gain_init: float = 1.0):
        super().__init__(grid, in_channels, out_channels, strides)
        self.gain = nn.Parameter(torch.full((grid.nz,), float(gain_init)))
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs=1)

    def forward(self, inp):
        proj = project_voxels(self.grid, inp.img_T_radar, inp.image_shape)
        f = sample_features_literal(inp.image_feats[0], proj)  # (B, N, C, V)
        vox = to_voxels((f * proj.mask[:, :, None].to(f.dtype)).sum(1), self.grid)  # (B, C, Z, Y, X)
        vox = vox * self.gain.view(1, 1, -1, 1, 1).to(vox.dtype)
        return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
'''


@pytest.fixture()
def installed_plugin(tmp_path, monkeypatch):
    """An installed distribution (dist-info with entry_points.txt on sys.path) providing ``gain_sampling``."""
    site = tmp_path / "site"
    (site / "tinyvt").mkdir(parents=True)
    (site / "tinyvt" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    info = site / "tinyvt-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tinyvt\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[lxl.view_transforms]\ngain_sampling = tinyvt:GainSampling\n")
    (info / "RECORD").write_text("")
    conf = tmp_path / "tinyvt_conf" / "view_transform"
    conf.mkdir(parents=True)
    (conf / "gain_sampling.yaml").write_text("name: gain_sampling\ngain_init: 0.5\n")
    monkeypatch.syspath_prepend(str(site))
    yield tmp_path / "tinyvt_conf"
    VIEW_TRANSFORMS._classes.pop("gain_sampling", None)
    sys.modules.pop("tinyvt", None)


def test_entry_point_plugin_is_found_and_passes_the_contract(installed_plugin):
    assert "gain_sampling" in VIEW_TRANSFORMS.names()
    cls = VIEW_TRANSFORMS.get("gain_sampling")
    assert cls.__module__ == "tinyvt" and cls.name == "gain_sampling"
    report = check_view_transform(cls, plugin_kwargs={"gain_init": 0.5})
    assert report["needs"] == ["image_feats"]


def test_entry_point_plugin_is_selected_from_hydra(installed_plugin):
    cfg = compose(["experiment=smoke", "view_transform=gain_sampling",
                   f"hydra.searchpath=[file://{installed_plugin}]"])
    assert cfg.view_transform.name == "gain_sampling" and cfg.view_transform.gain_init == 0.5
    model = build_model(cfg)
    assert float(model.camera.view_transform.gain[0]) == 0.5
    model.loss(make_batch(cfg, batch_size=2))["loss"].backward()
    assert model.camera.view_transform.gain.grad is not None


def test_a_broken_entry_point_names_the_plugin(tmp_path, monkeypatch):
    site = tmp_path / "site2"
    info = site / "brokenvt-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: brokenvt\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[lxl.view_transforms]\nbroken_vt = no_such_module:Thing\n")
    monkeypatch.syspath_prepend(str(site))
    with pytest.raises(ImportError, match="view transform plugin 'broken_vt' from entry point 'no_such_module:Thing'"):
        VIEW_TRANSFORMS.get("anything_missing")

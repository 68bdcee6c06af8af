"""Adding a built-in plugin is two files: its module in ``lxl/view_transform/`` and its YAML in
``conf/view_transform/``. In a copy of the package with exactly those two files added (nothing else edited), the
new plugin is registered, listed in the generated docs table, contract-checked and trained a step by the
registry-parametrised tests, and timed by ``lxl-bench``.
"""

import filecmp
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable

MODULE = '''
"""``toy_gain`` — a throwaway plugin for the two-files test: plain sampling of the first level with a learnt gain
per height bin, then height compression.

Input -> output: per level (B, N, C_I, h_l, w_l) -> (B, out_channels, Y, X).
Differs from ``sampling`` by reading one level only and scaling each height bin.
"""

import torch
from torch import nn

from lxl.view_transform.base import IMAGE_FEATS, VIEW_TRANSFORMS, HeightCompression, ViewTransform, ViewTransformOutput
from lxl.view_transform.lift import project_voxels, sample_features_literal, to_voxels


@VIEW_TRANSFORMS.register("toy_gain")
class ToyGain(ViewTransform):
    """Args as :class:`ViewTransform`, plus ``gain_init`` and ``num_convs`` (conf/view_transform/toy_gain.yaml)."""

    needs = frozenset({IMAGE_FEATS})
    summary = "first-level plain sampling with a learnt gain per height bin (test plugin)"

    def __init__(self, grid, in_channels, out_channels, strides, gain_init: float, num_convs: int):
        super().__init__(grid, in_channels, out_channels, strides)
        self.gain = nn.Parameter(torch.full((grid.nz,), float(gain_init)))
        self.compress = HeightCompression(in_channels, grid.nz, out_channels, num_convs)

    def forward(self, inp):
        proj = project_voxels(self.grid, inp.img_T_radar, inp.image_shape)
        f = sample_features_literal(inp.image_feats[0], proj)  # (B, N, C, V)
        vox = to_voxels((f * proj.mask[:, :, None].to(f.dtype)).sum(1), self.grid)  # (B, C, Z, Y, X)
        vox = vox * self.gain.view(1, 1, -1, 1, 1).to(vox.dtype)
        return ViewTransformOutput(bev=self.compress(vox), voxels=vox)
'''
YAML = "name: toy_gain\ngain_init: 0.5\nnum_convs: 1\n"
COPIED = ("lxl", "conf", "pyproject.toml", "tests/conftest.py", "tests/view_transform/test_contract.py",
          "tests/view_transform/test_plugins_train.py")
ADDED = ("lxl/view_transform/toy_gain.py", "conf/view_transform/toy_gain.yaml")


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def copy_with_plugin(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("repo")
    for rel in COPIED:
        src, dst = REPO / rel, root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dst)
    (root / ADDED[0]).write_text(textwrap.dedent(MODULE).lstrip())
    (root / ADDED[1]).write_text(YAML)
    return root


def _run(args, root: Path, timeout=900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1", "LXL_CONF_DIR": str(root / "conf")}
    return subprocess.run([PY, *args], cwd=root, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_copy_differs_from_the_repository_by_the_two_files_only(copy_with_plugin):
    root = copy_with_plugin
    copied = set()
    for rel in COPIED:
        copied |= ({f"{rel}/{f}" for f in _files(REPO / rel)} if (REPO / rel).is_dir() else {rel})
    assert _files(root) - copied == set(ADDED)
    changed = [f for f in copied if not filecmp.cmp(REPO / f, root / f, shallow=False)]
    assert changed == []


def test_the_plugin_is_registered_and_in_the_generated_table(copy_with_plugin):
    code = ("import lxl, lxl.view_transform as v; print(lxl.__file__); print(v.VIEW_TRANSFORMS.names()); "
            "print(v.catalog())")
    p = _run(["-c", code], copy_with_plugin, timeout=300)
    assert p.returncode == 0, p.stderr
    where, names, table = p.stdout.split("\n", 2)
    assert Path(where).is_relative_to(copy_with_plugin)  # the copy's package, not the installed one
    assert "'toy_gain'" in names
    assert "| `toy_gain` | `image_feats` | - | - | first-level plain sampling with a learnt gain" in table


@pytest.mark.slow
def test_the_registry_parametrised_tests_contract_check_and_train_it(copy_with_plugin):
    p = _run(["-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "-p", "no:xdist", "-m", "not slow", "-k",
              "toy_gain", "tests/view_transform/test_contract.py", "tests/view_transform/test_plugins_train.py"],
             copy_with_plugin)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "PASSED tests/view_transform/test_contract.py::test_contract[toy_gain]" in p.stdout
    assert "PASSED tests/view_transform/test_plugins_train.py::test_small_preset_trains_a_step[toy_gain]" in p.stdout


@pytest.mark.slow
def test_lxl_bench_times_it(copy_with_plugin, tmp_path):
    out = tmp_path / "bench.json"
    p = _run(["-m", "lxl.bench", "--preset", "smoke", "--quick", "--precision", "fp32", "--skip", "lss,model,ap",
              "--json", str(out)], copy_with_plugin)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = json.loads(out.read_text())["view_transform"]
    assert "toy_gain" in rows and "sampling" in rows
    toy = rows["toy_gain"]
    assert toy["fast_ms"] > 0 and toy["fast_fwd_bwd_ms"] > 0 and toy["impls"] == [None] and toy["scope"] == "lift"
    assert "toy_gain" in p.stdout  # the markdown tables

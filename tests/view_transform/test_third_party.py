"""Third-party view transforms: found through the ``lxl.view_transforms`` entry point, their configs through the
``lxl.configs`` entry point (lxl's Hydra search-path plugin), and the README's plugin guide works as written:
the package in its code blocks installs (editable and not), passes its own tests and trains a step."""

import json
import os
import re
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

import pytest
import torch
import yaml

from lxl.api import build_model, compose
from lxl.registry import config_folder, config_search_paths
from lxl.testing import check_view_transform, make_batch
from lxl.view_transform import VIEW_TRANSFORMS

PY = sys.executable
README = Path(__file__).resolve().parents[2] / "README.md"
# A README code block that starts with "# file: <path>" is one file of the example package, written verbatim.
FILE_BLOCK = re.compile(r"^```[\w-]*\n(?P<body># file: (?P<path>\S+)\n.*?)^```[ \t]*$", re.M | re.S)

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


def fake_distribution(site: Path, name: str, entry_points: str) -> None:
    """An installed distribution's metadata (dist-info with entry_points.txt) in the folder ``site``."""
    info = site / f"{name}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    (info / "RECORD").write_text("")


@pytest.fixture()
def installed_plugin(tmp_path, monkeypatch):
    """An installed distribution providing ``gain_sampling`` and, inside its package, its config folder."""
    site = tmp_path / "site"
    (site / "tinyvt" / "conf" / "view_transform").mkdir(parents=True)
    (site / "tinyvt" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    (site / "tinyvt" / "conf" / "view_transform" / "gain_sampling.yaml").write_text(
        "name: gain_sampling\ngain_init: 0.5\n")
    # a package must not be able to replace a built-in config: this one would change the built-in `sampling`
    (site / "tinyvt" / "conf" / "view_transform" / "sampling.yaml").write_text("name: gain_sampling\n")
    fake_distribution(site, "tinyvt", """\
        [lxl.view_transforms]
        gain_sampling = tinyvt:GainSampling
        [lxl.configs]
        tinyvt = tinyvt.conf
        """)
    monkeypatch.syspath_prepend(str(site))
    yield site
    VIEW_TRANSFORMS._classes.pop("gain_sampling", None)
    sys.modules.pop("tinyvt", None)


def test_lxl_search_path_plugin_is_installed():
    from hydra.core.plugins import Plugins
    from hydra.plugins.search_path_plugin import SearchPathPlugin

    found = [f"{c.__module__}.{c.__name__}" for c in Plugins.instance().discover(SearchPathPlugin)]
    assert "hydra_plugins.lxl_searchpath.LxlSearchPathPlugin" in found, (
        f"Hydra does not see lxl's search-path plugin ({found}): reinstall lxl (pip install -e .)")


def test_entry_point_plugin_is_found_and_passes_the_contract(installed_plugin):
    assert "gain_sampling" in VIEW_TRANSFORMS.names()
    cls = VIEW_TRANSFORMS.get("gain_sampling")
    assert cls.__module__ == "tinyvt" and cls.name == "gain_sampling"
    report = check_view_transform(cls, plugin_kwargs={"gain_init": 0.5})
    assert report["needs"] == ["image_feats"]


def test_entry_point_configs_are_on_the_search_path_without_importing(installed_plugin):
    folder = (installed_plugin / "tinyvt" / "conf").resolve().as_posix()
    assert ("lxl.configs:tinyvt", f"file://{folder}") in config_search_paths()
    assert "tinyvt" not in sys.modules  # located, not imported


def test_entry_point_plugin_is_selected_from_hydra(installed_plugin):
    cfg = compose(["experiment=smoke", "view_transform=gain_sampling"])  # no hydra.searchpath needed
    assert cfg.view_transform.name == "gain_sampling" and cfg.view_transform.gain_init == 0.5
    model = build_model(cfg)
    assert float(model.camera.view_transform.gain[0].detach()) == 0.5
    model.loss(make_batch(cfg, batch_size=2))["loss"].backward()
    assert model.camera.view_transform.gain.grad is not None
    # the package's folder comes after lxl's conf/: its `sampling.yaml` does not shadow the built-in one
    assert compose(["experiment=smoke", "view_transform=sampling"]).view_transform.name == "sampling"


def test_config_folder_references():
    assert config_folder("pkg://some.pkg.conf") == "pkg://some.pkg.conf"
    assert config_folder("file:///abs/conf") == "file:///abs/conf"
    assert config_folder("no_such_module_xyz.conf") == "pkg://no_such_module_xyz.conf"  # left to Hydra
    hydra_conf = Path(sys.modules["hydra"].__file__).parent / "conf"
    assert config_folder("hydra.conf") == f"file://{hydra_conf.resolve().as_posix()}"


def test_a_broken_entry_point_names_the_plugin(tmp_path, monkeypatch):
    site = tmp_path / "site2"
    fake_distribution(site, "brokenvt", "[lxl.view_transforms]\nbroken_vt = no_such_module:Thing\n")
    monkeypatch.syspath_prepend(str(site))
    with pytest.raises(ImportError, match="view transform plugin 'broken_vt' from entry point 'no_such_module:Thing'"):
        VIEW_TRANSFORMS.get("anything_missing")


# ------------------------------------------------------------------------ the README's plugin guide, end to end


def readme_package_files(text: str | None = None) -> dict[str, str]:
    """``{relative path: content}`` of the README's ``# file:`` code blocks."""
    return {m["path"]: m["body"] for m in FILE_BLOCK.finditer(README.read_text() if text is None else text)}


def write_package(dest: Path, files: dict[str, str]) -> Path:
    """Write the files under ``dest``; returns the project folder (the one holding pyproject.toml)."""
    for rel, body in files.items():
        path = dest / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(body)
    projects = [dest / Path(rel).parent for rel in files if Path(rel).name == "pyproject.toml"]
    assert len(projects) == 1, f"expected one pyproject.toml among the README's files: {sorted(files)}"
    return projects[0]


def run(cmd, env, cwd, timeout=300) -> subprocess.CompletedProcess:
    p = subprocess.run([str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise AssertionError(f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stdout[-3000:]}\n"
                             f"{p.stderr[-5000:]}")
    return p


PIP_OFFLINE = ["-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index"]


def install(project: Path, mode: str, where: Path, env: dict) -> tuple[str, dict, Path]:
    """Install the project as a user would, offline with the setuptools of lxl's environment.

    ``wheel``: a regular (non-editable) install into a target folder put on ``PYTHONPATH``. ``editable``:
    ``pip install -e`` into a fresh virtual environment layered on lxl's (its site-packages added as a site
    folder, so lxl and torch are importable there). Returns (python, env, where the package must be imported from).
    """
    env = {**env, "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}
    if mode == "wheel":
        site = where / "site"
        run([PY, *PIP_OFFLINE, "--target", site, project], env, where)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(site), env.get("PYTHONPATH")) if p)
        return PY, env, site
    venv = where / "venv"
    run([PY, "-m", "venv", "--without-pip", venv], env, where)
    py = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    purelib = run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], env, where).stdout.strip()
    parent = sysconfig.get_paths()["purelib"]  # lxl's environment (lxl, torch, hydra, setuptools, pip, pytest)
    (Path(purelib) / "_lxl_parent_env.pth").write_text(f"import site; site.addsitedir({parent!r})\n")
    run([py, *PIP_OFFLINE, "-e", project], env, where)
    return str(py), env, project


@pytest.fixture(scope="module")
def readme_project(tmp_path_factory) -> Path:
    files = readme_package_files()
    assert {"lxl-plugin-example/pyproject.toml", "lxl-plugin-example/lxl_plugin_example/__init__.py",
            "lxl-plugin-example/lxl_plugin_example/conf/view_transform/gain_sampling.yaml",
            "lxl-plugin-example/tests/test_gain_sampling.py"} <= set(files), sorted(files)
    return write_package(tmp_path_factory.mktemp("readme_plugin"), files)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["wheel", "editable"])
def test_readme_plugin_package_installs_and_trains(mode, readme_project, tmp_path, smoke_data, lxl_env):
    py, env, home = install(readme_project, mode, tmp_path, lxl_env)
    # every command runs outside the project folder, so the installed package is the one imported
    probe = ("import importlib.util, json; from lxl.registry import config_search_paths; "
             "print(json.dumps([importlib.util.find_spec('lxl_plugin_example').origin, config_search_paths()]))")
    origin, paths = json.loads(run([py, "-c", probe], env, tmp_path).stdout)
    assert Path(origin).resolve().is_relative_to(home.resolve()), (origin, home)
    conf = (home / "lxl_plugin_example" / "conf").resolve()
    assert ["lxl.configs:lxl_plugin_example", f"file://{conf.as_posix()}"] in paths, paths
    assert (conf / "view_transform" / "gain_sampling.yaml").is_file()  # package data shipped

    if mode == "wheel":  # the package's own tests (the contract); once: they do not depend on the install mode
        run([py, "-m", "pytest", "-q", "-p", "no:cacheprovider", readme_project / "tests"], env, tmp_path)

    out = tmp_path / "run"
    run([py, "-m", "lxl.harness.train", "experiment=smoke", "view_transform=gain_sampling", f"paths.output_dir={out}",
         f"paths.data_dir={smoke_data}", "trainer.epochs=1", "trainer.max_steps=1", "trainer.limit_val_frames=1",
         "trainer.visualise_frames=0"], env, tmp_path)
    resolved = yaml.safe_load((out / "config_resolved.yaml").read_text())
    assert resolved["view_transform"] == {"name": "gain_sampling", "gain_init": 0.5}  # the package's YAML
    state = torch.load(out / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    assert state["global_step"] == 1
    gain = state["model"]["camera.view_transform.gain"]
    assert gain.shape == (5,) and not torch.equal(gain, torch.full((5,), 0.5))  # the plugin's parameter trained
    assert json.loads((out / "final_metrics.json").read_text())["entire_area"]

"""The package's layout: a built-in plugin is its module + its YAML, found without a list; no plugin imports another
plugin; the shared maths imports one way (``fast_lift`` -> ``lift``, ``assist`` -> ``radar_depth`` -> ``lift``,
``splat`` -> ``cache``); the docs' plugin table is generated."""

from pathlib import Path

import pytest

import lxl.view_transform as vt_pkg
from lxl.api import config_dir
from lxl.testing import import_graph, plugin_config
from lxl.view_transform import MODULES, VIEW_TRANSFORMS, builtin_names, catalog, check_view_transform_config
from lxl.view_transform.base import plugin_options

PKG = Path(vt_pkg.__file__).parent
ROOT = PKG.parents[1]
PLUGIN_MODULES = {VIEW_TRANSFORMS.get(n).__module__.rpartition(".")[2]: n for n in builtin_names()}
SHARED = sorted(set(MODULES) - set(PLUGIN_MODULES))


GRAPH = import_graph("lxl")


def imported_modules(module: str) -> set[str]:
    """Modules of this package that ``module`` imports, anywhere in its source (an import inside a function
    counts too)."""
    prefix = "lxl.view_transform."
    return {d[len(prefix):] for d in GRAPH[prefix + module] if d.startswith(prefix)}


def test_every_module_is_discovered_and_the_shared_ones_are_the_known_maths():
    on_disk = sorted(p.stem for p in PKG.glob("*.py") if not p.stem.startswith("_"))
    assert sorted(MODULES) == on_disk
    # a new shared-maths module is a deliberate choice
    assert SHARED == ["assist", "base", "cache", "fast_lift", "lift", "radar_depth", "splat"]


@pytest.mark.parametrize("module", sorted(PLUGIN_MODULES))
def test_a_plugin_module_registers_one_plugin_named_after_itself_and_has_its_yaml(module):
    assert PLUGIN_MODULES[module] == module
    assert [n for n in builtin_names() if VIEW_TRANSFORMS.get(n).__module__.endswith("." + module)] == [module]
    assert (config_dir() / "view_transform" / f"{module}.yaml").is_file()


@pytest.mark.parametrize("name", builtin_names())
def test_the_yaml_is_the_one_place_of_the_options(name):
    """The YAML sets exactly the constructor's options, and the constructor has no default for any of them."""
    accepted, required, open_ = plugin_options(VIEW_TRANSFORMS.get(name))
    node = plugin_config(name, point_features=["x", "y", "z"]) if "point_features" in accepted else plugin_config(name)
    assert not open_ and sorted(required) == sorted(accepted) == sorted(k for k in node if k != "name")
    assert check_view_transform_config(node) is VIEW_TRANSFORMS.get(name)


def test_every_view_transform_yaml_belongs_to_a_built_in_plugin():
    assert sorted(p.stem for p in (config_dir() / "view_transform").glob("*.yaml")) == builtin_names()


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_plugin_imports_another_plugin(module):
    plugins = imported_modules(module) & set(PLUGIN_MODULES)
    assert not plugins, f"{module}.py imports the plugin module(s) {sorted(plugins)}: shared maths belongs in {SHARED}"


def test_the_shared_maths_imports_one_way():
    assert "fast_lift" not in imported_modules("lift"), "lift.py must not import fast_lift.py (fast_lift imports lift)"
    assert imported_modules("lift") == set() and imported_modules("cache") == set()
    assert imported_modules("fast_lift") <= {"lift", "cache"}
    assert imported_modules("base") <= {"lift"}
    assert imported_modules("radar_depth") == {"lift"} and imported_modules("splat") == {"cache"}
    assert imported_modules("assist") == {"base", "radar_depth"}


def test_the_import_scanner_sees_imports():
    assert imported_modules("sampling") >= {"base", "fast_lift", "lift"}
    assert imported_modules("fast_lift") == {"lift", "cache"}


def test_the_docs_plugin_table_is_generated_from_the_registry():
    doc = ROOT / "docs" / "view_transforms.md"
    assert doc.read_text() == catalog(), (
        "docs/view_transforms.md is stale: python -c \"import lxl.view_transform as v; "
        "open('docs/view_transforms.md', 'w').write(v.catalog())\"")
    for name in builtin_names():
        assert f"| `{name}` |" in doc.read_text()


def test_the_readme_points_to_the_generated_table_instead_of_keeping_one():
    readme = (ROOT / "README.md").read_text()
    assert "docs/view_transforms.md" in readme
    assert "| name |" not in readme.split("### Writing a plugin")[0].split("## The model and its view-transform")[1]

"""Hydra search-path plugin: the config folders that installed packages declare in the ``lxl.configs`` group.

A third-party plugin package ships its Hydra configs (``view_transform/<name>.yaml``, ...) inside the package and
declares the folder in its ``pyproject.toml``::

    [project.entry-points."lxl.configs"]
    my_plugin = "my_plugin.conf"

Hydra discovers this module because it lives in the ``hydra_plugins`` namespace package (installed with lxl),
and calls :meth:`LxlSearchPathPlugin.manipulate_search_path` whenever a config is composed: by ``lxl-train``,
``lxl-eval``, ``lxl-sweep`` and ``lxl.api.compose`` alike, so ``view_transform=<name>`` works without any
``hydra.searchpath`` override. The folders are APPENDED after lxl's own ``conf/``: a package cannot replace a
built-in config, only add new ones. Hydra runs every installed search-path plugin for every Hydra app, so this
one imports nothing heavy and never raises (a broken entry point is reported as a warning).
"""

from __future__ import annotations

import warnings

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin


class LxlSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        try:
            from lxl.registry import config_search_paths

            present = {element.path for element in search_path.get_path()}
            for provider, path in config_search_paths():
                if path not in present:
                    search_path.append(provider=provider, path=path)
                    present.add(path)
        except Exception as e:  # never break composing (nor another project's Hydra app) over a plugin
            warnings.warn(f"lxl: could not add the 'lxl.configs' config folders to Hydra's search path: {e}",
                          stacklevel=2)

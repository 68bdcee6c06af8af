"""The package's import graph (read from the source, every import statement, lazy ones included): no cycle,
``common`` imports no other part, no job module imports ``cli``, the package's ``__init__`` imports none."""

from lxl.testing import import_cycles, import_graph

NAME = "lxl.bench"


def _graph() -> dict[str, set[str]]:
    """The package's modules by short name (``__init__`` for the package) -> the package modules they import."""
    def short(m: str) -> str:
        return "__init__" if m == NAME else m[len(NAME) + 1:]

    inside = {m: deps for m, deps in import_graph("lxl").items() if m == NAME or m.startswith(NAME + ".")}
    return {short(m): {short(d) for d in deps if d in inside} for m, deps in inside.items()}


def test_the_graph_is_read():
    g = _graph()
    assert {"__init__", "__main__", "common", "machine", "lift", "model", "precision", "targets", "render",
            "cli"} <= set(g)
    assert g["__main__"] == {"cli"}
    assert {"common", "machine", "lift", "model", "precision", "targets", "render"} <= g["cli"]


def test_no_cycle():
    assert import_cycles(_graph()) == []


def test_only_the_entry_points_import_cli_and_common_imports_no_part():
    g = _graph()
    importers = {n for n, deps in g.items() if "cli" in deps}
    assert importers == {"__main__"}, importers
    assert g["common"] == set(), g["common"]
    assert g["__init__"] == set(), g["__init__"]
    for job in ("machine", "lift", "model", "render"):
        assert "common" in g[job], job  # the shared constants and helpers come from common, not from each other

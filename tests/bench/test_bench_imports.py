"""The package's import graph (read from the source, every import statement, lazy ones included): no cycle,
``common`` imports no other part, no job module imports ``cli``, the package's ``__init__`` imports none."""

import ast
from pathlib import Path

import lxl.bench

PKG = Path(lxl.bench.__file__).resolve().parent
NAME = "lxl.bench"


def _imports(path: Path) -> set[str]:
    """The ``lxl.bench`` modules ``path`` imports (``lxl.bench`` itself as ``__init__``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from . import x / from .x import y
                base = NAME if path.name == "__init__.py" or node.level == 1 else None
                assert base is not None, f"{path.name}: relative import beyond the package"
                mod = f"{base}.{node.module}" if node.module else base
                targets = [mod] + ([f"{mod}.{a.name}" for a in node.names] if not node.module else [])
            else:
                mod = node.module or ""
                targets = [mod] + ([f"{mod}.{a.name}" for a in node.names] if mod == NAME else [])
        else:
            continue
        for t in targets:
            if t == NAME:
                out.add("__init__")
            elif t.startswith(NAME + "."):
                sub = t[len(NAME) + 1:].split(".")[0]
                if (PKG / f"{sub}.py").is_file():
                    out.add(sub)
    return out


def _graph() -> dict[str, set[str]]:
    return {p.stem: _imports(p) - {p.stem} for p in sorted(PKG.glob("*.py"))}


def test_the_graph_is_read():
    g = _graph()
    assert {"__init__", "__main__", "common", "machine", "lift", "model", "precision", "targets", "render",
            "cli"} <= set(g)
    assert g["__main__"] == {"cli"}
    assert {"common", "machine", "lift", "model", "precision", "targets", "render"} <= g["cli"]


def test_no_cycle():
    g = _graph()
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(n, path):
        state[n] = 1
        for m in sorted(g.get(n, ())):
            assert state.get(m) != 1, "import cycle: " + " -> ".join(path + [n, m])
            if m not in state:
                visit(m, path + [n])
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n, [])


def test_only_the_entry_points_import_cli_and_common_imports_no_part():
    g = _graph()
    importers = {n for n, deps in g.items() if "cli" in deps}
    assert importers == {"__main__"}, importers
    assert g["common"] == set(), g["common"]
    assert g["__init__"] == set(), g["__init__"]
    for job in ("machine", "lift", "model", "render"):
        assert "common" in g[job], job  # the shared constants and helpers come from common, not from each other

"""The package's import structure: no circle anywhere, and the layering the docs promise.

The graph is read from the source (AST), function-local imports included: a lazy import that closes a circle is
still a circle for a reader.
"""

import ast
from pathlib import Path

import pytest

import lxl

ROOT = Path(lxl.__file__).resolve().parent


def _module_files() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _module_files()


def _owner(name: str) -> str | None:
    """The lxl module a dotted name lives in (``lxl.eval.flatten`` -> ``lxl.eval``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> set[str]:
    """The lxl modules ``module`` imports, anywhere in its body."""
    out = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # ``from pkg import sub`` imports the module pkg.sub when it exists, else a name of pkg
            targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module
                       for a in node.names]
        else:
            continue
        out |= {t for t in map(_owner, (t for t in targets if t.split(".")[0] == "lxl")) if t and t != module}
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_lazy_and_from_imports():
    # lxl.harness.rundir imports lxl.harness.checkpoint inside a function; lxl.harness.train imports the trainer
    assert "lxl.harness.checkpoint" in GRAPH["lxl.harness.rundir"]
    assert "lxl.harness.trainer" in GRAPH["lxl.harness.train"]


def test_no_import_cycles_anywhere():
    assert _cycles(GRAPH) == []


HARNESS_APPS = ("lxl.harness.train", "lxl.harness.evaluate", "lxl.harness.sweep")


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m.startswith("lxl.")))
def test_no_module_imports_an_app(module):
    """The apps sit on top: nothing (the other apps included) imports the training, evaluation or sweep app."""
    assert not (GRAPH[module] & set(HARNESS_APPS)), f"{module} imports {sorted(GRAPH[module] & set(HARNESS_APPS))}"


def test_the_model_side_does_not_import_the_harness():
    model_side = [m for m in MODULES if m.split(".")[1:2] and m.split(".")[1] in
                  ("model", "build", "types", "registry", "geometry", "radar", "image", "view_transform", "fusion",
                   "head", "eval")]
    offenders = {m: sorted(t for t in GRAPH[m] if t.startswith("lxl.harness")) for m in model_side}
    assert {m: t for m, t in offenders.items() if t} == {}


def test_the_top_level_holds_the_model_wiring_only():
    top = sorted(p.stem for p in ROOT.glob("*.py"))
    assert top == ["__init__", "api", "build", "errors", "io", "model", "registry", "testing", "types"]

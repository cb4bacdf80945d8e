"""The package layers of docs/architecture.md: no import cycle, no import against the order.

Every ``import`` and ``from ... import`` of a ``torchcap`` module counts, at module
level or inside a function (a lazy import still makes the dependency), except those
under ``if TYPE_CHECKING:``, which only the type checker runs.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "torchcap"
DOC = ROOT / "docs" / "architecture.md"


def _layers() -> dict[str, int]:
    """Module prefix -> layer, read from the table of docs/architecture.md."""
    text = DOC.read_text(encoding="utf-8")
    block = text.split("<!-- layers -->")[1].split("<!-- /layers -->")[0]
    out: dict[str, int] = {}
    for line in block.splitlines():
        m = re.match(r"\|\s*(\d+)\s*\|([^|]*)\|", line)
        if m:
            for name in re.findall(r"`([\w.]+)`", m.group(2)):
                out[name] = int(m.group(1))
    return out


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("torchcap"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join([*pkg, base] if base else pkg)
            if base.startswith("torchcap"):
                subs = [f"{base}.{a.name}" for a in node.names
                        if (PACKAGE.parent / f"{base}.{a.name}".replace(".", "/")).with_suffix(
                            ".py").is_file()]
                # `from torchcap.rig import joints` names the module torchcap.rig.joints
                found.update(subs if len(subs) == len(node.names) else [base, *subs])
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        mod = _module(path)
        graph[mod] = _imports(ast.parse(path.read_text(encoding="utf-8")), mod,
                              path.name == "__init__.py") - {mod}
    return graph


def _layer(module: str, layers: dict[str, int]) -> int:
    if module == "torchcap":
        return max(layers.values()) + 1  # the facade, above all
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in layers:
            return layers[".".join(parts[:k])]
    raise AssertionError(f"{module} has no layer in docs/architecture.md; add its package")


def _package(module: str) -> str:
    return ".".join(module.split(".")[:2])


def test_every_module_has_a_layer() -> None:
    layers = _layers()
    assert len(layers) > 20, "the layer table of docs/architecture.md was not found"
    for mod in _graph():
        _layer(mod, layers)


def test_imports_follow_the_layer_order() -> None:
    layers = _layers()
    bad = []
    for mod, deps in _graph().items():
        for dep in deps:
            if _package(dep) == _package(mod):
                continue  # inside one package (cycles are checked below)
            a, b = _layer(mod, layers), _layer(dep, layers)
            if b > a or (b == a and a > 0):  # the core modules of layer 0 are one group
                bad.append(f"{mod} (layer {_layer(mod, layers)}) imports {dep} "
                           f"(layer {_layer(dep, layers)})")
    assert not bad, "imports against docs/architecture.md's layer order:\n" + "\n".join(bad)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if dep not in graph:
                continue
            if state.get(dep) == 1:
                return [*stack[stack.index(dep):], dep]
            if dep not in state:
                found = walk(dep)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = walk(node)
            if found:
                return found
    return None


def test_no_import_cycle() -> None:
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_checks_can_fail() -> None:
    graph = {"torchcap.a": {"torchcap.b"}, "torchcap.b": {"torchcap.c"},
             "torchcap.c": {"torchcap.a"}}
    assert _cycle(graph) == ["torchcap.a", "torchcap.b", "torchcap.c", "torchcap.a"]
    assert _cycle({"torchcap.a": {"torchcap.b"}, "torchcap.b": set()}) is None
    tree = ast.parse("from torchcap.io import gltf\nif TYPE_CHECKING:\n    import torchcap.fit\n"
                     "def f():\n    from torchcap.fit.stages import run_stages\n")
    assert _imports(tree, "torchcap.rig.x", False) == {"torchcap.io.gltf", "torchcap.fit.stages"}
    layers = _layers()
    assert _layer("torchcap.fit.stages", layers) > _layer("torchcap.rig.template", layers)
    with pytest.raises(AssertionError, match="has no layer"):
        _layer("elsewhere.module", layers)

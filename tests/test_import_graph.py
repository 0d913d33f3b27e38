"""The package's own import graph has no cycle, and its layers run one way.

What counts: every ``import aeronet.x`` / ``from aeronet.x import y`` statement that can run,
at module level (also inside ``try``/``if`` blocks) and, in the strict graph, inside functions
too (lazy imports, e.g. the studies importing the simulator inside ``run``). Not counted:
statements under ``if TYPE_CHECKING:`` (annotations only, never run) and the registry's import
strings (plugins are resolved by name at run time, which is the point of a registry).
``from aeronet.x import y`` is an edge to ``aeronet.x.y`` when that is a module, else to
``aeronet.x``; the implicit import of a parent package is not an edge (package ``__init__``
files import nothing of their children).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "aeronet"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.Module, lazy: bool) -> list[ast.stmt]:
    """Import statements that can run: module level, and inside functions if ``lazy``."""
    found: list[ast.stmt] = []

    class Visitor(ast.NodeVisitor):
        def visit_If(self, node: ast.If) -> None:
            if _is_type_checking(node.test):
                for n in node.orelse:
                    self.visit(n)
            else:
                self.generic_visit(node)

        def visit_Import(self, node: ast.Import) -> None:
            found.append(node)

        def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
            found.append(node)

        def visit_FunctionDef(self, node: ast.AST) -> None:
            if lazy:
                self.generic_visit(node)

        visit_AsyncFunctionDef = visit_FunctionDef

    Visitor().visit(tree)
    return found


def import_graph(lazy: bool = False) -> dict[str, set[str]]:
    """``module -> {aeronet modules it imports}`` (at module level; also lazily if ``lazy``)."""
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in _imports(ast.parse(path.read_text()), lazy):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:  # relative import
                    anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in modules else base)
            for t in targets:
                while t and t not in modules and "." in t:
                    t = t.rsplit(".", 1)[0]  # `import aeronet.x.y.z` of an attribute path
                if t in modules and t != name:
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def dfs(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                return [*stack[stack.index(m) :], m]
            if m not in state:
                found = dfs(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = dfs(n)
            if found:
                return found
    return None


def test_the_checker_finds_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_graph_sees_the_known_edges() -> None:
    g = import_graph()
    assert "aeronet.config" in g["aeronet.core.simulator"]
    assert "aeronet.core.motion" in g["aeronet.core.simulator"]
    assert "aeronet.channel.rate" in g["aeronet.allocation.common"]


@pytest.mark.parametrize("lazy", [False, True], ids=["module-level", "with-lazy-imports"])
def test_aeronet_has_no_import_cycle(lazy: bool) -> None:
    cycle = find_cycle(import_graph(lazy))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_layers_run_one_way() -> None:
    """config reads no experiments; core reads no mobility/envs/planners/experiments; envs do
    not import experiments (rendering is aeronet.render). Lazy imports included."""
    g = import_graph(lazy=True)

    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for m in g[todo.pop()]:
                if m not in seen:
                    seen.add(m)
                    todo.append(m)
        return seen

    assert not {m for m in reach("aeronet.config") if m.startswith("aeronet.experiments")}
    for name in g:
        if name.startswith("aeronet.core"):
            bad = {
                m
                for m in g[name]
                if m.split(".")[1] in ("mobility", "envs", "planners", "experiments")
            }
            assert not bad, f"{name} imports {bad}"
        if name.startswith("aeronet.envs"):
            assert not {m for m in g[name] if m.startswith("aeronet.experiments")}, name

"""The package's import graph: no circle between modules, the library never imports the command line, the
kernels stand alone.

The graph is read from the source (``ast``), not by importing it: every ``from .x import``,
``from ..x import``, ``from granwarp.x import`` and ``import granwarp.x``, at module level and inside
functions alike (a function-local import still ties the two modules together). ``granwarp/`` holds the
package ``granwarp``, the top-level ``kernels/`` folder the package ``granwarp.kernels``. Run this file
with Python to print the graph's edges and the circles that remain.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: package name -> folder
SOURCES = {"granwarp": ROOT / "granwarp", "granwarp.kernels": ROOT / "kernels"}

#: Edges ``(importer, imported)`` of circles between modules outside the command line and the
#: post-processing layer, kept out of the check until those modules are reworked; each one must still
#: exist (drop it from here once it is gone).


def module_files() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the package (``__init__.py`` is the package)."""
    found = {}
    for package, folder in SOURCES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


def _scopes(tree):
    """``(import node, inside a function)`` for every import statement of a module's tree."""
    stack = [(tree, False)]
    while stack:
        node, local = stack.pop()
        for child in ast.iter_child_nodes(node):
            inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, local
            stack.append((child, inner))


def import_edges(modules=None) -> list[tuple[str, str, int, bool]]:
    """``(importer, imported, line, inside a function)`` for every import of one package module by another.

    ``from .a import b`` is an edge to ``granwarp.a.b`` when that is a module, else to ``granwarp.a``;
    the parent packages a dotted import runs implicitly are not edges.
    """
    modules = module_files() if modules is None else modules
    edges = []
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, local in _scopes(tree):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name if is_package else name.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        base = base.rpartition(".")[0]
                    source = f"{base}.{node.module}" if node.module else base
                else:
                    source = node.module or ""
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    targets.append(sub if sub in modules else source)
            else:
                targets = [alias.name for alias in node.names]
            for target in targets:
                while target and target not in modules:  # ``import granwarp.a.b`` of a module: its longest known prefix
                    target = target.rpartition(".")[0]
                if target and target != name and (name, target, node.lineno, local) not in edges:
                    edges.append((name, target, node.lineno, local))
    return edges


def circles(pairs) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan) of the directed ``pairs``: the
    circles of the graph, each sorted, sorted."""
    graph = {}
    for a, b in pairs:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        top = stack.pop()
                        on_stack.discard(top)
                        component.append(top)
                        if top == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return sorted(found)


def _describe(edges, component):
    inside = sorted({(a, b) for a, b, *_ in edges if a in component and b in component})
    return ", ".join(f"{a} -> {b}" for a, b in inside)


def test_no_circles_between_modules():
    """Refuse a circle in the import graph, function-level imports included."""
    edges = import_edges()
    remaining = circles({(a, b) for a, b, *_ in edges})
    assert not remaining, "import circles: " + "; ".join(_describe(edges, c) for c in remaining)


def test_library_never_imports_the_cli():
    """Refuse an import of granwarp.cli by any module outside it."""
    bad = [
        f"{a} (line {line})"
        for a, b, line, _ in import_edges()
        if (b == "granwarp.cli" or b.startswith("granwarp.cli.")) and not (a == "granwarp.cli" or a.startswith("granwarp.cli."))
    ]
    assert not bad, f"the library imports granwarp.cli: {', '.join(bad)}"


def test_kernels_import_only_kernels():
    """Refuse an import of a granwarp module outside granwarp.kernels by a kernel module."""
    bad = [
        f"{a} -> {b} (line {line})"
        for a, b, line, _ in import_edges()
        if a.startswith("granwarp.kernels") and not b.startswith("granwarp.kernels")
    ]
    assert not bad, f"kernels import the library: {', '.join(bad)}"


def test_graph_sees_relative_absolute_and_local_imports(tmp_path):
    """Check that the reader finds relative, absolute, submodule and function-level imports, and circles."""
    (tmp_path / "pkg").mkdir()
    files = {
        "pkg/__init__.py": "from .a import f\n",
        "pkg/a.py": "from . import b\n\ndef f():\n    from .c import g\n",
        "pkg/b.py": "import pkg.c\n",
        "pkg/c.py": "from pkg.a import f\nimport numpy\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).write_text(text)
    modules = {"pkg": tmp_path / "pkg/__init__.py", **{f"pkg.{k}": tmp_path / f"pkg/{k}.py" for k in "abc"}}
    edges = import_edges(modules)
    assert sorted((a, b, local) for a, b, _, local in edges) == [
        ("pkg", "pkg.a", False),
        ("pkg.a", "pkg.b", False),
        ("pkg.a", "pkg.c", True),
        ("pkg.b", "pkg.c", False),
        ("pkg.c", "pkg.a", False),
    ]
    assert circles({(a, b) for a, b, *_ in edges}) == [["pkg.a", "pkg.b", "pkg.c"]]


if __name__ == "__main__":
    all_edges = import_edges()
    for a, b, line, local in sorted(all_edges):
        print(f"{a} -> {b}  line {line}{'  (in a function)' if local else ''}")
    for component in circles({(a, b) for a, b, *_ in all_edges}):
        print("circle:", _describe(all_edges, component))

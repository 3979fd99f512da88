"""The import graph of ``src/``: every ``import`` statement (module level and inside functions, relative
ones resolved), no cycle between modules.

Importing ``a.b.c`` runs the ``__init__`` of ``a`` and ``a.b`` too, so an import also depends on the
packages above its target, except the importing module's own packages (they are already being imported
when it runs). ``if TYPE_CHECKING:`` blocks count like any other import.
"""
from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def module_names(src: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under ``src`` (packages by their ``__init__``)."""
    out = {}
    for p in sorted(src.rglob("*.py")):
        parts = list(p.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(path: Path, name: str, is_package: bool) -> list[tuple[str, int]]:
    """(absolute target, line) for every import statement in the file, relative imports resolved."""
    pkg = name.split(".") if is_package else name.split(".")[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[:len(pkg) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, node.lineno))
            out += [(f"{mod}.{a.name}", node.lineno) for a in node.names]  # kept only where a module
    return out


def import_graph(src: Path = SRC) -> dict[str, dict[str, int]]:
    """module -> {imported module of ``src``: first line}; targets include the packages above them."""
    mods = module_names(src)
    graph: dict[str, dict[str, int]] = {m: {} for m in mods}
    for m, path in mods.items():
        own = {".".join(m.split(".")[:i]) for i in range(1, len(m.split(".")) + 1)}
        for target, line in _imports(path, m, path.name == "__init__.py"):
            parts = target.split(".")
            for i in range(1, len(parts) + 1):
                t = ".".join(parts[:i])
                if t in mods and t not in own:
                    graph[m].setdefault(t, line)
    return graph


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One cycle (a list of modules, the first repeated at the end) per strongly connected component
    with more than one module or a self-import (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    sccs: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, {})))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1 or v in graph.get(v, {}):
                    sccs.append(sorted(comp))
    cycles = []
    for comp in sccs:  # a shortest path back to the component's first module
        members, start = set(comp), comp[0]
        prev, frontier, found = {start: None}, [start], None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        found = v
                        break
                    if w in members and w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path = [start]
        v = found
        while v is not None and v != start:
            path.append(v)
            v = prev[v]
        cycles.append([start] + path[1:][::-1] + [start])
    return cycles


def _describe(graph, cycle: list[str]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_src_has_no_import_cycle():
    graph = import_graph()
    assert "contingency.episode.run" in graph and "reach.solve" in graph  # the walk found both packages
    assert "contingency.planners.base" in graph["contingency.planners.contingency.planner"]
    cycles = find_cycles(graph)
    assert not cycles, "import cycles in src/:\n" + "\n".join(_describe(graph, c) for c in cycles)


def test_the_checker_finds_a_cycle_through_a_function_level_import(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from .b import f\n")
    (pkg / "a.py").write_text("def g():\n    from pkg.sub import b\n    return b\n")
    (pkg / "sub" / "b.py").write_text("from ..c import h\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    (pkg / "d.py").write_text("from pkg import a\n")  # imports a, nothing imports d: not on a cycle
    graph = import_graph(tmp_path)
    assert graph["pkg.a"] == {"pkg.sub": 2, "pkg.sub.b": 2} and graph["pkg.sub.b"] == {"pkg.c": 1}
    assert graph["pkg.d"] == {"pkg.a": 1}
    cycles = find_cycles(graph)
    assert cycles == [["pkg.a", "pkg.sub.b", "pkg.c", "pkg.a"]]  # the shortest way round
    assert find_cycles({"x": {"x": 1}}) == [["x", "x"]]
    assert find_cycles({"x": {"y": 1}, "y": {}}) == []


#: Libraries that may be imported inside a function (heavy, needed only to draw or for a dask cluster).
LATE_OK = ("matplotlib", "imageio", "distributed", "pandas")  # pandas: optional, only for --format parquet


def late_imports(src: Path = SRC, package: str = "contingency") -> list[tuple[str, int, str]]:
    """(module, line, imported module) of every import inside a function of ``package``."""
    out = []
    for m, path in module_names(src).items():
        if m.split(".")[0] != package:
            continue
        for fn in ast.walk(ast.parse(path.read_text())):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for n in ast.walk(fn):
                    if isinstance(n, ast.Import):
                        out += [(m, n.lineno, a.name) for a in n.names]
                    elif isinstance(n, ast.ImportFrom):
                        out.append((m, n.lineno, "." * n.level + (n.module or "")))
    return sorted(set(out))


def test_contingency_imports_late_only_heavy_libraries():
    """A late import never dodges a cycle: inside functions only the heavy drawing / cluster libraries,
    and the command line's subcommands (``contingency --help`` stays instant; see cli.py)."""
    bad = [f"{m}:{line} imports {target}" for m, line, target in late_imports()
           if target.split(".")[0] not in LATE_OK and m != "contingency.cli"]
    assert not bad, "late imports:\n" + "\n".join(bad)
    assert any(m == "contingency.sim.animation" for m, _, _ in late_imports())  # the walk sees them

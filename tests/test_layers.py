"""The package's import graph has no cycle and keeps the layers of docs/overview.md, "Layers".

Every ``import`` and ``from ... import`` of ``gpnet_datagen.*``, absolute or relative, is an
edge, wherever it stands: a deferred import (inside a function) runs later, but it still ties
the two modules together, so it counts; the messages mark it as deferred.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "gpnet_datagen"
FOLDERS = ("schemas", "workers", "storage", "render", "datagen")

# What each layer may import besides its own folder. ``root`` is the package's ``__init__.py``,
# which re-exports the public API; no folder may import it.
MAY_IMPORT: dict[str, frozenset[str]] = {
    "schemas": frozenset(),
    "workers": frozenset({"schemas"}),
    "storage": frozenset({"schemas"}),
    "render": frozenset({"schemas", "workers"}),
    "datagen": frozenset(FOLDERS),
    "root": frozenset({*FOLDERS, "root"}),
}

# Imports that break the rules today and are kept on purpose, each with its reason:
# (importing module, imported module) -> why. Empty: the code keeps every rule.
ALLOWED: dict[tuple[str, str], str] = {}


class Edge(NamedTuple):
    """One import of ``target`` at ``line``; ``deferred`` when it stands inside a function."""

    target: str
    line: int
    deferred: bool


Graph = dict[str, list[Edge]]


def module_name(path: Path) -> str:
    """``gpnet_datagen.storage.reader`` for ``storage/reader.py``; a package for its
    ``__init__.py``."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((PACKAGE, *parts))


def package_files() -> dict[str, Path]:
    """Every module of the package (the root ``__init__.py`` and the folders, nested ones
    included), by dotted name."""
    paths = [ROOT / "__init__.py"]
    for folder in FOLDERS:
        paths += sorted((ROOT / folder).rglob("*.py"))
    return {module_name(p): p for p in paths}


def _imports(tree: ast.Module) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement of ``tree`` with whether it stands inside a function."""
    found: list[tuple[ast.Import | ast.ImportFrom, bool]] = []

    def visit(node: ast.AST, deferred: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                found.append((child, deferred))
            inner = isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            visit(child, deferred or inner)

    visit(tree, False)
    return found


def _resolve(name: str, node: ast.ImportFrom, is_package: bool) -> str:
    """The absolute module a ``from`` import names, relative ones resolved against ``name``."""
    if node.level == 0:
        return node.module or ""
    base = name.split(".")
    base = base[: len(base) - node.level + (1 if is_package else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(files: dict[str, Path]) -> Graph:
    """Edges from each module to the package modules it imports. ``from a import b`` points at
    ``a.b`` where that is a module, else at ``a``."""
    graph: Graph = {}
    for name, path in files.items():
        edges = graph.setdefault(name, [])
        is_package = path.name == "__init__.py"
        for node, deferred in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = _resolve(name, node, is_package)
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names
                ]
            for target in targets:
                if target == PACKAGE or target.startswith(PACKAGE + "."):
                    edges.append(Edge(target, node.lineno, deferred))
    return graph


def layer(module: str) -> str:
    """The folder a module belongs to, ``root`` for the package itself."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "root"


def _describe(edge: Edge) -> str:
    return f"line {edge.line}" + (", deferred" if edge.deferred else "")


def layer_violations(graph: Graph, allowed: dict[tuple[str, str], str]) -> list[str]:
    """One sentence per import against ``MAY_IMPORT`` that ``allowed`` does not excuse:
    module-level imports first, then deferred ones."""
    out = []
    for module, edges in sorted(graph.items()):
        for edge in edges:
            src, dst = layer(module), layer(edge.target)
            if dst == src and src != "root" or dst in MAY_IMPORT[src]:
                continue
            if (module, edge.target) not in allowed:
                may = sorted(MAY_IMPORT[src]) or "nothing of ours"
                text = (
                    f"{module} ({src}/) imports {edge.target} ({dst}/), {_describe(edge)}: "
                    f"{src}/ may import only {may}"
                )
                out.append((edge.deferred, text))
    return [text for _, text in sorted(out, key=lambda item: item[0])]


def _strongly_connected(graph: Graph) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph`` (iterative, no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    nodes = sorted(set(graph) | {e.target for es in graph.values() for e in es})
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(sorted({e.target for e in graph.get(start, [])})))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            for nxt in successors:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted({e.target for e in graph.get(nxt, [])}))))
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return components


def _cycle_in(component: list[str], graph: Graph) -> list[tuple[str, Edge]]:
    """One cycle through the component's first module: (importer, edge) steps, found by a
    breadth-first search that stays inside the component, so it is a shortest one."""
    members, start = set(component), component[0]
    came: dict[str, tuple[str, Edge]] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for edge in graph.get(node, []):
                if edge.target not in members or edge.target in came:
                    continue
                came[edge.target] = (node, edge)
                if edge.target == start:
                    steps = []
                    at = start
                    while True:
                        steps.append(came[at])
                        at = came[at][0]
                        if at == start:
                            return steps[::-1]
                following.append(edge.target)
        frontier = following
    raise AssertionError(f"no cycle through {start}")  # a component of 2+ always has one


def import_cycles(graph: Graph) -> list[str]:
    """One sentence per import cycle (a strongly connected set of modules, or a module that
    imports itself), naming one cycle's imports in order and which of them are deferred."""
    out = []
    for component in _strongly_connected(graph):
        self_import = any(e.target == component[0] for e in graph.get(component[0], []))
        if len(component) == 1 and not self_import:
            continue
        steps = _cycle_in(component, graph)
        path = " -> ".join(f"{src} ({_describe(edge)})" for src, edge in steps)
        kind = (
            "a cycle through deferred imports"
            if any(edge.deferred for _, edge in steps)
            else "a cycle of module-level imports"
        )
        out.append(f"{kind}: {path} -> {steps[0][0]}")
    return sorted(out)


def test_the_package_has_no_import_cycle():
    cycles = import_cycles(import_graph(package_files()))
    assert not cycles, "\n".join(cycles)


def test_every_import_keeps_the_layers():
    graph = import_graph(package_files())
    problems = layer_violations(graph, ALLOWED)
    assert not problems, "\n".join(problems)
    # an allow-list entry that no longer matches an import is stale: remove it
    edges = {(m, e.target) for m, es in graph.items() for e in es}
    assert not set(ALLOWED) - edges, f"stale ALLOWED entries: {sorted(set(ALLOWED) - edges)}"


def test_the_graph_sees_nested_relative_and_deferred_imports(tmp_path):
    sources = {
        "storage/__init__.py": "from . import a\n",
        "storage/a.py": "from ..schemas import b\nfrom .sub.c import x\n",
        "storage/sub/__init__.py": "",
        "storage/sub/c.py": (
            "import os\nclass K:\n    import gpnet_datagen.workers.d as d\n"
            "def f():\n    from gpnet_datagen import render\n"
        ),
        "schemas/b.py": "from ...outside import y\n",  # past the package: not ours
    }
    files = {}
    for relative, text in sources.items():
        path = tmp_path / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        parts = Path(relative).with_suffix("").parts
        files[".".join((PACKAGE, *parts[: -1 if parts[-1] == "__init__" else None]))] = path
    graph = import_graph(files)
    assert graph == {
        f"{PACKAGE}.storage": [Edge(f"{PACKAGE}.storage.a", 1, False)],
        f"{PACKAGE}.storage.a": [
            Edge(f"{PACKAGE}.schemas.b", 1, False),
            Edge(f"{PACKAGE}.storage.sub.c", 2, False),
        ],
        f"{PACKAGE}.storage.sub": [],
        f"{PACKAGE}.storage.sub.c": [
            Edge(f"{PACKAGE}.workers.d", 3, False),  # a class body runs at import
            Edge(PACKAGE, 5, True),  # ``render`` is not among ``files``: the package it is in
        ],
        f"{PACKAGE}.schemas.b": [],
    }
    # and the real package: the root's re-exports and its deferred imports are seen
    real = import_graph(package_files())
    assert any(e.deferred for es in real.values() for e in es)
    assert any(e.target.startswith(f"{PACKAGE}.schemas.config") for e in real[PACKAGE])


def test_the_checks_fail_on_a_cycle_and_a_layer_violation():
    s, w, st = "gpnet_datagen.schemas.a", "gpnet_datagen.workers.b", "gpnet_datagen.storage.c"
    graph = {
        s: [Edge(w, 3, False)],  # schemas imports workers: a violation, and half a cycle
        w: [Edge(s, 5, True)],  # a deferred import closes it
        st: [Edge(st, 7, False), Edge("gpnet_datagen.render.d", 9, False)],
        "gpnet_datagen.datagen.e": [Edge(st, 1, False), Edge(PACKAGE, 2, False)],
        PACKAGE: [Edge(s, 1, False)],
    }
    cycles = import_cycles(graph)
    assert cycles == [
        f"a cycle of module-level imports: {st} (line 7) -> {st}",
        f"a cycle through deferred imports: {s} (line 3) -> {w} (line 5, deferred) -> {s}",
    ]
    problems = layer_violations(graph, {})
    assert len(problems) == 3, problems
    assert problems[0].startswith(f"gpnet_datagen.datagen.e (datagen/) imports {PACKAGE} (root/)")
    assert problems[1].startswith(f"{s} (schemas/) imports {w} (workers/), line 3:")
    assert problems[2].startswith(f"{st} (storage/) imports gpnet_datagen.render.d (render/)")
    # the allow-list excuses exactly what it names
    assert len(layer_violations(graph, {(s, w): "synthetic"})) == 2


# The rooms of a folder (its sub-packages), and which other rooms of the same folder each may
# import. A folder's loose modules may import any of its rooms (``annotate`` runs them all), and
# every room may import the folder's loose modules (``frames``, ``seeding``): the cycle test
# above keeps the two directions from meeting.
ROOMS: dict[str, dict[str, frozenset[str]]] = {
    "workers": {
        "mesh": frozenset(),
        "hands": frozenset(),
        "grasps": frozenset({"hands"}),
        "physics": frozenset({"grasps", "hands"}),
        "scenes": frozenset({"mesh", "grasps", "hands", "physics"}),
    },
    "datagen": {
        "bench": frozenset(),
        "inspection": frozenset(),
        "trials": frozenset({"inspection"}),
    },
    "storage": {"checks": frozenset(), "loaders": frozenset()},
}
MOST_MODULES = 15


def room(module: str) -> str | None:
    """The sub-package of its folder a module stands in, None for a folder's loose modules."""
    parts = module.split(".")
    return parts[2] if len(parts) > 3 else None


def room_violations(graph: Graph) -> list[str]:
    """One sentence per import from one room of a folder into another that ``ROOMS`` forbids."""
    out = []
    for module, edges in sorted(graph.items()):
        src = room(module)
        for edge in edges:
            dst = room(edge.target)
            if layer(module) != layer(edge.target) or src is None or dst in (None, src):
                continue
            may = ROOMS[layer(module)][src]
            if dst not in may:
                out.append(
                    f"{module} ({layer(module)}/{src}/) imports {edge.target} "
                    f"({layer(module)}/{dst}/), {_describe(edge)}: {src}/ may import only "
                    f"{sorted(may) or 'its own folder loose modules'}"
                )
    return out


def test_every_import_keeps_the_rooms_of_its_folder():
    problems = room_violations(import_graph(package_files()))
    assert not problems, "\n".join(problems)


def test_every_room_is_named_in_the_rules_and_says_what_it_computes():
    for folder in FOLDERS:
        rooms = sorted(p.parent.name for p in (ROOT / folder).glob("*/__init__.py"))
        if folder == "schemas":
            continue  # schemas/config is one record type's home, not a room of rules
        assert rooms == sorted(ROOMS.get(folder, {})), (folder, rooms)
        for name in rooms:
            doc = ast.get_docstring(ast.parse((ROOT / folder / name / "__init__.py").read_text()))
            assert doc and "May import" in " ".join(doc.split()), (
                f"{folder}/{name}: say what it may import"
            )


def test_no_folder_holds_more_than_fifteen_modules():
    crowded = {}
    for folder in [ROOT / f for f in FOLDERS] + [
        p.parent for f in FOLDERS for p in (ROOT / f).glob("*/__init__.py")
    ]:
        modules = [p for p in folder.glob("*.py") if p.name != "__init__.py"]
        if len(modules) > MOST_MODULES:
            crowded[str(folder.relative_to(ROOT))] = len(modules)
    assert not crowded, f"more than {MOST_MODULES} modules: {crowded}"


def test_the_room_check_fails_on_an_import_against_the_rules():
    hands, grasps = "gpnet_datagen.workers.hands.hand", "gpnet_datagen.workers.grasps.hinge"
    graph = {hands: [Edge(grasps, 4, False)], grasps: [Edge(hands, 2, False)]}
    problems = room_violations(graph)
    assert len(problems) == 1 and problems[0].startswith(
        f"{hands} (workers/hands/) imports {grasps}"
    )

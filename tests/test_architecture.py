"""Architecture checks on the source: no import cycle among advslam's modules, counting the imports inside
functions (the lazy ones that keep CLI start-up fast) and under ``TYPE_CHECKING``, which a runtime check would
miss until the one call path that closes the loop."""

from __future__ import annotations

import ast
from pathlib import Path


import advslam

ROOT = Path(advslam.__file__).resolve().parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imported(node: ast.AST, module: str, is_package: bool, known: set[str]) -> list[str]:
    """The advslam modules an import statement loads: ``from P import x`` names module P.x when that is a
    module, else P itself."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative: resolve against this module's package
            pkg = module.split(".") if is_package else module.split(".")[:-1]
            pkg = pkg[:len(pkg) - node.level + 1]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
    out = []
    for name in names:
        while name and name not in known:  # import a.b.c of a non-module attribute: its module
            name = name.rpartition(".")[0]
        if name:
            out.append(name)
    return out


def import_graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], str]]:
    """Module -> the advslam modules it imports anywhere in its body, and ``file:line`` of each edge."""
    mods = _modules()
    known = set(mods)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    where: dict[tuple[str, str], str] = {}
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for dep in _imported(node, mod, path.name == "__init__.py", known):
                    if dep != mod:
                        graph[mod].add(dep)
                        where.setdefault((mod, dep), f"{path.relative_to(ROOT.parent)}:{node.lineno}")
    return graph, where


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan). Written here because the
    standard library's graphlib reports only the first cycle it meets, and networkx is not a dependency."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _describe(graph, where, comps) -> str:
    lines = []
    for comp in comps:
        lines.append("cycle among " + ", ".join(comp) + ":")
        lines += [f"  {a} -> {b}  ({where[a, b]})" for a in comp for b in sorted(graph[a]) if b in comp]
    return "\n".join(lines)


def test_the_checker_sees_function_level_imports_and_finds_cycles():
    graph, _ = import_graph()
    # surrogates.py loads each loader only inside the builder that needs it.
    assert {"advslam.attacks.tflite_torch", "advslam.attacks.feature_losses",
            "advslam.attacks.timm_surrogate"} <= graph["advslam.attacks.surrogates"]
    assert "advslam.attacks.surrogates" not in graph["advslam.attacks.tflite_torch"]
    toy = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(toy) == [["a", "b", "c"]] and cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_attacks():
    graph, where = import_graph()
    sub = {m: {d for d in deps if d.startswith("advslam.attacks")} for m, deps in graph.items()
           if m.startswith("advslam.attacks")}
    comps = cycles(sub)
    assert not comps, _describe(graph, where, comps)


def test_no_import_cycle_in_the_package():
    graph, where = import_graph()
    comps = cycles(graph)
    assert not comps, _describe(graph, where, comps)


def test_the_house_shows_the_study():
    """Few modules loose at the top (the study's stages are subpackages) and no module too long to read."""
    loose = sorted(p.name for p in ROOT.glob("*.py"))
    assert len(loose) <= 8, f"modules loose at the top of advslam/: {loose}; put them in a subpackage"
    long = {str(p.relative_to(ROOT)): n for p in ROOT.rglob("*.py") if (n := len(p.read_text().splitlines())) > 600}
    assert not long, f"modules over 600 lines: {long}; split them by what they do"

"""Layering of the wavjax package, read from the sources with ast (no import is executed).

Every import inside the package, at module level or inside a function, is an edge. The graph has no cycle, and no
module imports a private (underscore) name of another module.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "wavjax"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def imports() -> tuple[tuple[str, str, str | None], ...]:
    """(importer, imported module, imported name or None) for every import of a wavjax module by a wavjax module."""
    mods = modules()
    out = []
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                out += [(mod, a.name, None) for a in node.names if a.name.split(".")[0] == "wavjax"]
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(mod, is_pkg, node)
                if target.split(".")[0] != "wavjax":
                    continue
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    out.append((mod, sub, None) if sub in mods else (mod, target, a.name))
    return tuple(out)


def graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in modules()}
    for src, dst, _ in imports():
        if dst != src and dst in g:
            g[src].add(dst)
    return g


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_import_graph_has_no_cycle():
    assert cycles(graph()) == []


def test_no_module_imports_a_private_name_of_another():
    bad = [(src, f"{dst}.{name}") for src, dst, name in imports() if name and name.startswith("_") and dst != src]
    bad += [(src, dst) for src, dst, name in imports() if name is None and dst.split(".")[-1].startswith("_")]
    assert bad == []


def test_the_checker_sees_imports():
    """The parser finds known edges (so an empty answer above means something)."""
    g = graph()
    assert "wavjax.basis" in g["wavjax.kernels"] and "wavjax.quadrature" in g["wavjax.basis"]
    assert "wavjax.studies.sweep" in g["wavjax.cli"]  # a function-level import counts


# The geometry layer at the bottom: these import nothing of wavjax but each other.
BOTTOM = {
    "wavjax.basis",
    "wavjax.quadrature",
    "wavjax.geometry",
    "wavjax.padding",
    "wavjax.runtime",
    "wavjax.glcontext",
}


def test_the_bottom_layer_imports_only_itself():
    g = graph()
    assert {m: sorted(g[m] - BOTTOM) for m in BOTTOM if g[m] - BOTTOM} == {}


def test_data_structures_do_not_import_the_algorithms_above_them():
    g = graph()
    assert not {d for d in g["wavjax.hierarchy"] if d.startswith(("wavjax.discontinuity", "wavjax.kernels"))}
    assert not {d for m in g if m.startswith("wavjax.visibility") for d in g[m] if d == "wavjax.kernels"}
    assert not {
        d for m in ("wavjax.display.gl", "wavjax.display.gouraud") for d in g[m] if d.startswith("wavjax.visibility")
    }


HARNESSES = ("paper_repro", "experiments", "benchmarks", "scripts")


def test_harnesses_import_no_private_name_of_the_library():
    """Studies, figures and benchmarks use wavjax through its public names only (ast, nothing imported)."""
    bad = []
    for folder in HARNESSES:
        for path in sorted((ROOT / folder).rglob("*.py")):
            where = path.relative_to(ROOT)
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("wavjax"):
                    bad += [f"{where}: {node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
                    if any(p.startswith("_") for p in node.module.split(".")):
                        bad.append(f"{where}: {node.module}")
                elif isinstance(node, ast.Import):
                    bad += [
                        f"{where}: {a.name}"
                        for a in node.names
                        if a.name.startswith("wavjax") and any(p.startswith("_") for p in a.name.split("."))
                    ]
    assert bad == []

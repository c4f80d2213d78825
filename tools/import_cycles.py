"""Import cycles among kneepipe's modules, counting function-level imports (issue 26 item 6).

Not a test. Builds the graph module -> kneepipe modules it imports (``import`` and
``from ... import`` anywhere in the file: top level, inside functions, under ``TYPE_CHECKING``),
resolving ``from pkg import name`` to ``pkg.name`` when that is a module, and prints every
strongly connected component of more than one module with the edges inside it, marking the
imports that sit inside a function (the usual way a cycle is dodged). A package ``__init__`` is
a module like any other, so a submodule importing its own package's re-exports shows as a cycle.
``importlib.import_module`` calls are not seen.

    python tools/import_cycles.py
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "kneepipe"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def is_package(mod: str, modules: set[str]) -> bool:
    return any(m.startswith(mod + ".") for m in modules)


def imports_of(path: Path, mod: str, modules: set[str]) -> list[tuple[str, bool, int]]:
    """(target module, inside a function, line) for every kneepipe import of the file."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            f = in_func or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import):
                for a in child.names:
                    if a.name.split(".")[0] == "kneepipe" and a.name in modules:
                        out.append((a.name, f, child.lineno))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = pkg.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    src = ".".join(base + ([child.module] if child.module else []))
                else:
                    src = child.module or ""
                if src.split(".")[0] != "kneepipe":
                    continue
                for a in child.names:
                    sub = f"{src}.{a.name}"
                    if sub in modules:
                        out.append((sub, f, child.lineno))
                    elif src in modules:
                        out.append((src, f, child.lineno))
            visit(child, f)

    visit(tree, False)
    return [(t, f, ln) for t, f, ln in out if t != mod]


def sccs(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(10000)

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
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
            out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def main() -> None:
    files = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}
    modules = set(files)
    edges = {m: imports_of(p, m, modules) for m, p in files.items()}
    graph = {m: {t for t, _, _ in e} for m, e in edges.items()}
    comps = [c for c in sccs(graph) if len(c) > 1]
    n_func = sum(f for e in edges.values() for _, f, _ in e)
    print(
        f"{len(modules)} modules, {sum(len(e) for e in edges.values())} kneepipe imports "
        f"({n_func} inside functions); cycles: {len(comps)}"
    )
    for comp in comps:
        print("cycle:", ", ".join(comp))
        inside = set(comp)
        for m in comp:
            for t, f, ln in sorted(set(edges[m]), key=lambda e: e[2]):
                if t in inside:
                    print(f"  {m}:{ln} -> {t}{'  (in a function)' if f else ''}")


if __name__ == "__main__":
    main()

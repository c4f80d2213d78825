"""Count kneepipe's public functions whose docstrings have numpydoc Parameters / Returns sections.

Not a test: a measure for issue 26 item 6. A public function is a module-level ``def`` whose
name has no leading underscore (methods are not counted). It has Parameters when its docstring
has a ``Parameters`` section, or it takes no arguments; it has Returns when its docstring has a
``Returns`` (or ``Yields``) section, or it is annotated ``-> None``.

    python tools/docstring_coverage.py [package-dir ...]   # default: every kneepipe subpackage
"""

from __future__ import annotations

import ast
import re
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "kneepipe"
SECTION = r"^\s*{}\s*\n\s*-{{3,}}\s*$"


def has_section(doc: str, *names: str) -> bool:
    return any(re.search(SECTION.format(n), doc, re.MULTILINE) for n in names)


def takes_arguments(fn: ast.FunctionDef) -> bool:
    a = fn.args
    return bool(a.posonlyargs or a.args or a.kwonlyargs or a.vararg or a.kwarg)


def returns_none(fn: ast.FunctionDef) -> bool:
    return isinstance(fn.returns, ast.Constant) and fn.returns.value is None


def package_of(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0] if len(rel.parts) > 1 else "(top level)"


def count(paths: list[Path]) -> dict[str, list[int]]:
    """Per package: [public functions, with Parameters, with Parameters and Returns]."""
    out: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    missing: dict[str, list[str]] = defaultdict(list)
    for path in paths:
        tree = ast.parse(path.read_text(), str(path))
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            if node.name.startswith("_"):
                continue
            doc = ast.get_docstring(node) or ""
            params = has_section(doc, "Parameters") or not takes_arguments(node)
            returns = has_section(doc, "Returns", "Yields") or returns_none(node)
            row = out[package_of(path)]
            row[0] += 1
            row[1] += params
            row[2] += params and returns
            if not (params and returns):
                missing[package_of(path)].append(
                    f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name}"
                    f"{'' if params else ' [Parameters]'}{'' if returns else ' [Returns]'}"
                )
    count.missing = missing  # type: ignore[attr-defined]
    return out


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "-v"]
    dirs = [Path(a).resolve() for a in args] or [ROOT]
    paths = sorted(p for d in dirs for p in ([d] if d.is_file() else d.rglob("*.py")))
    table = count(paths)
    print(f"{'package':<14} {'public':>6} {'Parameters':>10} {'+Returns':>8}")
    tot = [0, 0, 0]
    for pkg in sorted(table):
        n, p, pr = table[pkg]
        tot = [tot[0] + n, tot[1] + p, tot[2] + pr]
        print(f"{pkg:<14} {n:>6} {p:>10} {pr:>8}")
    print(f"{'total':<14} {tot[0]:>6} {tot[1]:>10} {tot[2]:>8}")
    if "-v" in sys.argv:
        for pkg in sorted(count.missing):  # type: ignore[attr-defined]
            for line in count.missing[pkg]:  # type: ignore[attr-defined]
                print(line)


if __name__ == "__main__":
    main()

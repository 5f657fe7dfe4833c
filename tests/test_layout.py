"""The shape of the code base: no import cycle between modules of ``orepack`` and ``app``, no
library file over ~500 lines without a reason at its top, and ``ruff`` clean."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("orepack", "app")
MAX_LINES = 500


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    """The absolute module of ``from ...name import x`` inside ``mod``."""
    if level == 0:
        return name or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """``module -> modules of the project it imports``, at any depth of the file except under
    ``if TYPE_CHECKING:`` (types only, never run). ``from pkg import name`` counts as an
    import of ``pkg.name`` when that is a module, else of ``pkg``."""
    files = {
        _module_name(p, root): p
        for pkg in PACKAGES
        for p in (root / pkg).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        skip: set[int] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                skip.update(id(n) for b in node.body for n in ast.walk(b))
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_pkg, node.level, node.module)
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names
                ]
            for t in targets:
                while t and t not in files:  # a name inside a module: the module
                    t = t.rpartition(".")[0]
                if t and t != mod and not mod.startswith(t + "."):
                    # a module importing its own package's __init__ is not an edge we judge
                    graph[mod].add(t)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_planted_cycle(tmp_path):
    (tmp_path / "orepack").mkdir()
    (tmp_path / "app").mkdir()
    (tmp_path / "orepack" / "__init__.py").write_text("")
    (tmp_path / "app" / "__init__.py").write_text("")
    (tmp_path / "orepack" / "a.py").write_text("from .b import x\n")
    (tmp_path / "orepack" / "b.py").write_text("def f():\n    from orepack import a\n")
    (tmp_path / "orepack" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import y\n"
    )
    (tmp_path / "app" / "d.py").write_text("import orepack.c\n")
    g = import_graph(tmp_path)
    assert g["orepack.a"] == {"orepack.b"} and g["orepack.b"] == {"orepack.a"}
    assert g["orepack.c"] == set() and g["app.d"] == {"orepack.c"}
    assert find_cycles(g) == [["orepack.a", "orepack.b"]]


def test_no_import_cycle_between_modules():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_library_files_are_short_or_say_why():
    long = []
    for p in sorted((ROOT / "orepack").rglob("*.py")):
        n = len(p.read_text().splitlines())
        head = "\n".join(p.read_text().splitlines()[:40]).lower()
        if n > MAX_LINES and "why this file is long" not in head:
            long.append(f"{p.relative_to(ROOT)} ({n} lines)")
    assert not long, "over 500 lines without 'Why this file is long' at the top: " + ", ".join(long)


def _ruff() -> list[str]:
    exe = Path(sys.executable).with_name("ruff")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("ruff")
    if found:
        return [found]
    pytest.skip("ruff is not installed (pip install ruff)")


def test_ruff_check_and_format():
    ruff = _ruff()
    for args in (["check", "."], ["format", "--check", "."]):
        r = subprocess.run(ruff + args, cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, f"ruff {' '.join(args)}:\n{r.stdout}{r.stderr}"

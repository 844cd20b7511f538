"""The package layers: ``model`` imports nothing of ``rtl`` or ``gen``, ``rtl`` imports
``model`` only, ``gen`` sits on top; no import cycles among the project's modules.

The import graph is read with :mod:`ast` from the source files (every ``import`` statement,
also those inside functions), so an edge cannot hide behind a lazy import."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAYERS = {"model": 0, "rtl": 1, "gen": 2}     # a module may import its own layer or lower ones


def _modules() -> dict:
    """``{"chebyshade.model.config": path, ...}`` for every source module of the project."""
    mods = {"chebyshade": ROOT / "chebyshade" / "__init__.py",
            "chebyshade.__main__": ROOT / "chebyshade" / "__main__.py"}
    for pkg in LAYERS:
        for f in sorted((ROOT / pkg).glob("*.py")):
            name = f"chebyshade.{pkg}" if f.stem == "__init__" else f"chebyshade.{pkg}.{f.stem}"
            mods[name] = f
    return mods


def _imports(name: str, path: Path, known: set) -> set:
    """The project modules that module ``name`` imports (resolved, relative ones too)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from . import x`` / ``from .m import f``: a submodule or a name of the module
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def _graph() -> dict:
    mods = _modules()
    return {n: _imports(n, p, set(mods)) for n, p in mods.items()}


def _layer(name: str):
    parts = name.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


def test_no_upward_imports():
    bad = [f"{a} imports {b}" for a, deps in _graph().items() for b in sorted(deps)
           if _layer(a) is not None and _layer(b) is not None and _layer(b) > _layer(a)]
    assert not bad, "imports against the layers model < rtl < gen:\n" + "\n".join(bad)


def test_no_import_cycles():
    g = _graph()
    # package __init__ modules re-export their submodules; an edge into a package from its
    # own submodule would be a cycle through __init__, and counts like any other
    state, stack, cycles = {}, [], []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(g.get(n, ())):
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_graph_sees_the_imports():
    """The walker itself: it finds known edges (relative, from-package and in-function)."""
    g = _graph()
    assert "chebyshade.model.config" in g["chebyshade.model.blocks"] or \
        "chebyshade.model.fixed" in g["chebyshade.model.blocks"]
    assert "chebyshade.model.blocks" in g["chebyshade.rtl.units"]
    assert "chebyshade.gen.cli" in g["chebyshade.__main__"]
    assert _layer("chebyshade.gen.cli") == 2 and _layer("chebyshade.model") == 0

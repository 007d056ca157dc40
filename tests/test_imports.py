"""The package's import graph has no circle, no arrow back to the package face, no private crossing.

The walk is static (``ast``): every ``import`` and ``from ... import`` of a pushrs module, at module
level or inside a function, is an arrow. Importing ``pushrs.a.b`` is an arrow to ``pushrs.a.b``
only (Python also runs the parents' ``__init__``, but counting that would put every module in a
circle with the package face). ``from pushrs.a import b`` is an arrow to ``pushrs.a.b`` when ``b``
is a module, else to ``pushrs.a`` itself.

Run as a script (``python3 tests/test_imports.py``) it prints what it finds, allow-list ignored.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "python" / "pushrs"

# Private modules meant for the package's own use: importing them (or names from them) is fine.
PRIVATE_MODULES = frozenset({"pushrs._core", "pushrs._check", "pushrs._io", "pushrs._load",
                             "pushrs._files", "pushrs._contract"})

# Modules that may import the package face: the face itself and ``python -m pushrs``.
FACE_IMPORTERS = frozenset({"pushrs", "pushrs.__main__"})

# Known exceptions to the rules below, each (importing module, imported module) with a comment
# saying why; none today.
ALLOWED: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Arrow:
    """One import of a pushrs module by another: ``source`` imports ``target`` at ``line``."""

    source: str
    target: str
    line: int
    names: tuple[str, ...] = ()  # names taken from ``target`` (``from target import names``)


def module_names(root: Path, package: str) -> dict[str, Path]:
    """Map every module of the package under ``root`` to its file."""
    out = {}
    # A stub stands for an extension module (``_core.pyi`` for the built ``_core``).
    stubs = [p for p in root.rglob("*.pyi") if not p.with_suffix(".py").exists()]
    for path in sorted([*root.rglob("*.py"), *stubs]):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([package, *parts])] = path
    return out


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute name of a (possibly relative) ``from`` import inside ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def arrows(sources: Mapping[str, str], packages: Iterable[str] = ()) -> list[Arrow]:
    """Every import arrow between the modules of ``sources`` (module name -> source text).

    ``packages`` names the modules that are packages (an ``__init__``), for relative imports.
    """
    packages = set(packages)
    known = set(sources)
    out = []
    for module, text in sources.items():
        tree = ast.parse(text)
        aliases: dict[str, str] = {}  # local name bound to a pushrs module -> that module
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in known:
                        out.append(Arrow(module, alias.name, node.lineno))
                        aliases[alias.asname or alias.name] = alias.name
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(module, module in packages, node.level, node.module)
                if base not in known:
                    continue
                plain = []
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if sub in known:
                        out.append(Arrow(module, sub, node.lineno))
                        aliases[alias.asname or alias.name] = sub
                    else:
                        plain.append(alias.name)
                if plain:
                    out.append(Arrow(module, base, node.lineno, tuple(plain)))
        # `mod._private` on a name bound to another pushrs module is a private crossing too.
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and aliases[node.value.id] != module
            ):
                out.append(Arrow(module, aliases[node.value.id], node.lineno, (node.attr,)))
    return out


def cycles(edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The import circles: every strongly connected set of two or more modules, sorted."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        if a != b:
            graph.setdefault(a, set()).add(b)
            graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def face_imports(found: Iterable[Arrow], face: str = "pushrs") -> list[Arrow]:
    """Arrows to the package face from a module other than the face itself or ``__main__``."""
    return [a for a in found if a.target == face and a.source not in FACE_IMPORTERS]


def private_crossings(found: Iterable[Arrow]) -> list[Arrow]:
    """Arrows that take a private name (``_x``) from another module, or a private module."""
    out = []
    for a in found:
        if a.target in PRIVATE_MODULES or a.source == a.target:
            continue
        last = a.target.rsplit(".", 1)[-1]
        if _private(last) and last != "__main__" or any(_private(n) for n in a.names):
            out.append(a)
    return out


def package_arrows(root: Path = PACKAGE) -> list[Arrow]:
    files = module_names(root, "pushrs")
    sources = {m: p.read_text(encoding="utf-8") for m, p in files.items()}
    packages = {m for m, p in files.items() if p.name == "__init__.py"}
    return arrows(sources, packages)


def _allowed(a: Arrow) -> bool:
    return (a.source, a.target) in ALLOWED


def _show(found: Iterable[Arrow]) -> str:
    return "\n".join(
        f"  {a.source} -> {a.target} (line {a.line}{': ' + ', '.join(a.names) if a.names else ''})"
        for a in found
    )


# The walker itself: each rule must be able to fail.


def test_walker_finds_a_synthetic_cycle():
    sources = {
        "pushrs": "from pushrs.a import f\n",
        "pushrs.a": "from pushrs.b import g\n\ndef f():\n    return g()\n",
        "pushrs.b": "def g():\n    from pushrs import a\n    return a\n",
        "pushrs.c": "import pushrs.a\n",
    }
    found = arrows(sources, {"pushrs"})
    assert cycles((a.source, a.target) for a in found) == [["pushrs.a", "pushrs.b"]]
    sources["pushrs.b"] = "def g():\n    return 1\n"
    assert cycles((a.source, a.target) for a in arrows(sources, {"pushrs"})) == []


def test_walker_resolves_relative_imports_and_longer_cycles():
    sources = {
        "pushrs": "",
        "pushrs.sub": "from . import x\n",
        "pushrs.sub.x": "from .y import h\n",
        "pushrs.sub.y": "from ..z import k\n",
        "pushrs.z": "from pushrs.sub import x\n",
    }
    found = arrows(sources, {"pushrs", "pushrs.sub"})
    edges = {(a.source, a.target) for a in found}
    assert ("pushrs.sub.y", "pushrs.z") in edges
    assert cycles(edges) == [["pushrs.sub.x", "pushrs.sub.y", "pushrs.z"]]


def test_walker_finds_face_imports_and_private_names():
    sources = {
        "pushrs": "from pushrs.a import f\n",
        "pushrs.__main__": "import pushrs\n",
        "pushrs.a": "import pushrs\nfrom pushrs._io import atomic_savez\nfrom pushrs.b import _g, h\n",
        "pushrs.b": "from pushrs import a\n\ndef h():\n    return a._secret\n",
        "pushrs._io": "",
    }
    found = arrows(sources, {"pushrs"})
    assert [(a.source, a.target) for a in face_imports(found)] == [("pushrs.a", "pushrs")]
    crossings = {(a.source, a.target, a.names) for a in private_crossings(found)}
    assert crossings == {("pushrs.a", "pushrs.b", ("_g", "h")), ("pushrs.b", "pushrs.a", ("_secret",))}


# The package.


@pytest.fixture(scope="module")
def found() -> list[Arrow]:
    found = package_arrows()
    assert len(found) > 50, "the walk found too few imports: is PACKAGE right?"
    return found


def test_no_import_cycle(found):
    circles = cycles((a.source, a.target) for a in found if not _allowed(a))
    assert circles == [], f"import circles: {circles}"


def test_no_import_of_the_package_face_from_inside(found):
    bad = [a for a in face_imports(found) if not _allowed(a)]
    assert bad == [], "modules import the package face `pushrs` (import the module instead):\n" + _show(bad)


def test_no_private_name_across_modules(found):
    bad = [a for a in private_crossings(found) if not _allowed(a)]
    assert bad == [], "private names used across modules (make them public):\n" + _show(bad)


#: The package's floors, as docs/design.md draws them: a module imports only from its own floor
#: or below (the first name after ``pushrs.`` decides a module's floor).
FLOORS = {
    0: ("_core", "errors", "_check", "_io", "_load", "_files", "_contract", "rotations", "se3"),
    1: ("shapes", "pushers", "paper", "plots"),
    2: ("geometry", "data", "features", "metrics", "outcomes"),
    3: ("logs", "shards", "io", "sim", "render"),
    4: ("model",),
    5: ("baselines", "datasets"),
    6: ("evaluation", "experiments", "distributed", "real", "validation", "plan", "uncertainty"),
    7: ("cli", "bench", "predictor", "__main__"),
}


def floor_of(module: str) -> int | None:
    """The floor of ``pushrs.x[.y]`` (None for the package face and for an unknown module)."""
    parts = module.split(".")
    if len(parts) < 2:
        return None
    return next((f for f, names in FLOORS.items() if parts[1] in names), None)


def upward(found: Iterable[Arrow]) -> list[Arrow]:
    """The imports of a module from a higher floor than its own."""
    out = []
    for a in found:
        fs, ft = floor_of(a.source), floor_of(a.target)
        if fs is not None and ft is not None and ft > fs:
            out.append(a)
    return out


def test_floors_name_every_module(found):
    unknown = sorted({m for a in found for m in (a.source, a.target)
                      if m != "pushrs" and floor_of(m) is None})
    assert unknown == [], f"modules on no floor (add them to FLOORS and docs/design.md): {unknown}"


def test_upward_finds_an_arrow_up():
    a = Arrow(source="pushrs.shapes", target="pushrs.model.step", line=1, names=())
    b = Arrow(source="pushrs.model.step", target="pushrs.shapes", line=1, names=())
    assert upward([a, b]) == [a]


def test_no_import_from_a_higher_floor(found):
    bad = upward(found)
    assert bad == [], "imports from a higher floor (docs/design.md):\n" + _show(bad)


def test_allow_list_is_still_needed(found):
    present = {(a.source, a.target) for a in found}
    stale = sorted(ALLOWED - present)
    assert stale == [], f"allow-list entries no longer needed (remove them): {stale}"


if __name__ == "__main__":
    arrows_found = package_arrows()
    print(f"{len(arrows_found)} arrows")
    print("circles:", *cycles((a.source, a.target) for a in arrows_found), sep="\n  ")
    print("face imports:\n" + _show(face_imports(arrows_found)))
    print("private crossings:\n" + _show(private_crossings(arrows_found)))
    sys.exit(0)

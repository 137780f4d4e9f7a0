"""The package layout holds: a short top level, imports only downward, no import-time cycle,
and package faces that import cleanly (docs/architecture.md).

Imports are read with ``ast`` from the sources, so a lazy import inside a function and a
``TYPE_CHECKING`` import count as dependencies too; only the cycle check is limited to what
runs at import time.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "rwp_twin"

MAX_TOP_LEVEL_MODULES = 12
"""Modules directly in rwp_twin/ (``__init__`` and ``__main__`` included)."""

LAYERS: list[tuple[str, ...]] = [
    # infrastructure
    ("rwp_twin", "rwp_twin._numba_cache", "rwp_twin.errors", "rwp_twin.checks",
     "rwp_twin.shipped", "rwp_twin.params", "rwp_twin.model", "rwp_twin.options",
     "rwp_twin.jsonio",
     "rwp_twin.data"),
    ("rwp_twin.plant", "rwp_twin.estimators", "rwp_twin.experiments"),
    ("rwp_twin.control",),
    ("rwp_twin.sim",),
    ("rwp_twin.region", "rwp_twin.sizing"),
    ("rwp_twin.runtime",),
    ("rwp_twin.can",),
    ("rwp_twin.identify", "rwp_twin.studies", "rwp_twin.export", "rwp_twin.dashboard"),
    ("rwp_twin.commands",),
    ("rwp_twin.bench",),
    ("rwp_twin.cli", "rwp_twin.__main__"),
]
"""Lowest first. A module may import its own layer and the ones below, never one above;
modules of one layer may import each other as long as no cycle forms."""

FACES = ("rwp_twin.plant", "rwp_twin.control", "rwp_twin.sim", "rwp_twin.region",
         "rwp_twin.can.odrive")
"""The lazy package faces (PEP 562): re-exported names load their module on first use."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str) -> dict[str, set[str]]:
    """The package modules ``name`` imports: {"runtime": at import time, "typing": under
    TYPE_CHECKING, "lazy": inside a function}."""
    path = MODULES[name]
    is_package = path.name == "__init__.py"
    found: dict[str, set[str]] = {"runtime": set(), "typing": set(), "lazy": set()}

    def targets(node: ast.Import | ast.ImportFrom) -> set[str]:
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        else:
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            names = [f"{module}.{alias.name}" if f"{module}.{alias.name}" in MODULES
                     else module for alias in node.names]
        return {n for n in names if n in MODULES and n != name}

    def visit(body: list[ast.stmt], kind: str) -> None:
        for node in body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                found[kind] |= targets(node)
            elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                visit(node.body, "typing" if kind == "runtime" else kind)
                visit(node.orelse, kind)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                visit(node.body, "lazy")
            else:
                for field in ("body", "orelse", "finalbody", "handlers"):
                    inner = getattr(node, field, None)
                    if isinstance(inner, list):
                        visit(inner, kind)

    visit(ast.parse(path.read_text(encoding="utf-8")).body, "runtime")
    return found


IMPORTS = {name: _imports(name) for name in MODULES}


def _layer(name: str) -> int | None:
    best: tuple[int, int] | None = None
    for index, members in enumerate(LAYERS):
        for member in members:
            if name == member or (member != "rwp_twin" and name.startswith(member + ".")):
                if best is None or len(member) > best[1]:
                    best = (index, len(member))
    return None if best is None else best[0]


def _cycles(edges: dict[str, set[str]]) -> list[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(frozenset(component))
    return found


def test_top_level_stays_short():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, (
        f"{len(top)} modules at the top of rwp_twin/ (at most {MAX_TOP_LEVEL_MODULES}): "
        f"{', '.join(top)}; put new code in the package of its layer"
    )


def test_every_module_has_a_layer():
    homeless = sorted(name for name in MODULES if _layer(name) is None)
    assert not homeless, f"modules in no layer of LAYERS (add their package): {homeless}"


def test_no_upward_import():
    upward = []
    for name, found in IMPORTS.items():
        for kind, targets in found.items():
            for target in sorted(targets):
                if (_layer(target) or 0) > (_layer(name) or 0):
                    upward.append(f"{name} imports {target} ({kind})")
    assert not upward, "imports from a lower layer into a higher one:\n" + "\n".join(upward)


def test_no_cycle_at_import_time():
    cycles = _cycles({name: found["runtime"] for name, found in IMPORTS.items()})
    assert not cycles, f"import-time cycles: {[sorted(c) for c in cycles]}"


def test_no_cycle_even_through_type_only_imports():
    """Two modules that know each other only for types are still two modules that know each
    other: the cycles the regrouping found (can/protocol-startup, can/registry-rig,
    runtime/command_handler-engine-lifetime) now go through narrow Protocols."""
    edges = {name: found["runtime"] | found["typing"] for name, found in IMPORTS.items()}
    cycles = _cycles(edges)
    assert not cycles, f"cycles through TYPE_CHECKING imports: {[sorted(c) for c in cycles]}"


@pytest.mark.parametrize(
    "package", sorted(n for n, p in MODULES.items() if p.name == "__init__.py")
)
def test_package_face_imports_and_its_names_resolve(package):
    module = importlib.import_module(package)
    for name in getattr(module, "__all__", ()):
        assert getattr(module, name, None) is not None, f"{package}.__all__ names {name!r}"


@pytest.mark.parametrize("package", FACES)
def test_lazy_face_names_come_from_their_modules(package):
    face = importlib.import_module(package)
    assert sorted(face._EXPORTS) == sorted(face.__all__)
    for name, origin in face._EXPORTS.items():
        assert getattr(face, name) is getattr(importlib.import_module(origin), name), name


def test_lazy_faces_import_no_submodule_and_no_numba():
    # The CLI's parser needs control.layout's mode names; a face that imported every module
    # of its package would bring numba, scipy and python-control into `rwp-twin --help`.
    code = (
        "import sys\n"
        "import rwp_twin.plant, rwp_twin.control, rwp_twin.sim, rwp_twin.region\n"
        "loaded = sorted(m for m in sys.modules if m.count('.') >= 2 and m.startswith("
        "('rwp_twin.plant.', 'rwp_twin.control.', 'rwp_twin.sim.', 'rwp_twin.region.')))\n"
        "print(loaded, 'numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    assert out == "[] False", f"importing the faces loaded (submodules, numba): {out}"

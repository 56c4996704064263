"""The package layering the design states, read from the source with ``ast`` (nothing imported):
``torchref/`` imports none of ``training/``, ``viz/`` or ``planners/``; the deployment package
imports nothing of ``training/``; and no two files import each other in a loop, beyond the one
type-only loop between the gait state and the reference it carries."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("torchref", "training", "viz", "planners")
ALLOWED_CYCLES = {frozenset({"torchref.gait", "torchref.reference"})}
"""Type-only: a ``GaitState`` method returns a ``Reference`` and the reference reads the gait."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def _imports(path: Path, known: dict[str, Path]) -> set[str]:
    """Project modules a file imports anywhere (module level, ``TYPE_CHECKING`` blocks and
    function bodies alike: a lazy import is still a dependency)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = [f"{node.module}.{a.name}" for a in node.names]
            # ``from pkg import submodule`` depends on the submodule, not on all of pkg.
            names = subs if all(n in known for n in subs) else [node.module, *subs]
        else:
            continue
        found |= {n for n in names if n in known}
    return found


def _graph() -> dict[str, set[str]]:
    known = _modules()
    return {m: _imports(p, known) - {m} for m, p in known.items()}


def _strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Strongly connected components with more than one module (the import loops)."""
    names = sorted(graph)
    index = {n: i for i, n in enumerate(names)}
    edges = [(index[a], index[b]) for a, deps in graph.items() for b in deps]
    rows, cols = zip(*edges, strict=True) if edges else ((), ())
    adj = coo_matrix((np.ones(len(edges)), (rows, cols)), shape=(len(names), len(names)))
    _, labels = connected_components(adj, directed=True, connection="strong")
    comps: dict[int, set[str]] = {}
    for n, lab in zip(names, labels, strict=True):
        comps.setdefault(int(lab), set()).add(n)
    return [c for c in comps.values() if len(c) > 1]


def test_the_core_library_imports_none_of_the_applications():
    graph = _graph()
    bad = {m: sorted(d for d in deps if d.split(".")[0] != "torchref")
           for m, deps in graph.items() if m.startswith("torchref")}  # fmt: skip
    assert not {m: d for m, d in bad.items() if d}


def test_the_deployment_package_imports_nothing_of_training():
    graph = _graph()
    deploy = {m: deps for m, deps in graph.items() if m.startswith("torchref.deploy")}
    assert deploy, "torchref.deploy not found"
    assert not {m: sorted(d) for m, d in deploy.items() if any(x.startswith("training") for x in d)}


def test_no_import_loops_beyond_the_type_only_gait_reference_one():
    loops = [c for c in _strongly_connected(_graph()) if frozenset(c) not in ALLOWED_CYCLES]
    assert not loops, [sorted(c) for c in loops]


def test_the_loop_finder_finds_a_loop():
    # The check above must be able to fail: a three-module ring and a tail.
    ring = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert _strongly_connected(ring) == [{"a", "b", "c"}]

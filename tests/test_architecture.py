"""The package's import structure: no import loop, every import downward, no introspection of closures.

Read from the source (``ast``), every import counted, function-level ones too: a lazy import that
goes up a layer is still a dependency the layers forbid.
"""

from __future__ import annotations

import ast
import re
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

import robust_options

SOURCE = Path(robust_options.__file__).resolve().parent

# Layers, lowest first: a module may import from its own layer and those below. The package root
# (robust_options/__init__.py, the version and the env registrations) may be imported from anywhere.
LAYERS = (
    {"_io", "_lazy", "_safe_pickle", "_validation"},
    {"envs"},
    {"eval", "integrations"},
    {"algos"},
    {"_runs", "runs"},
    {"experiments"},
    {"cli"},
)


def _modules() -> dict[str, Path]:
    modules = {}
    for path in SOURCE.rglob("*.py"):
        parts = ("robust_options", *path.relative_to(SOURCE).with_suffix("").parts)
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


MODULES = _modules()


def _imported(path: Path) -> Iterator[tuple[int, str]]:
    """``(line, module)`` of every robust_options module ``path`` imports (``from m import x``: ``m.x``
    where that is a module)."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found = set()
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name and name not in found:
                found.add(name)
                yield node.lineno, name


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) == 1:
        return None  # the root
    for rank, layer in enumerate(LAYERS):
        if parts[1] in layer:
            return rank
    raise AssertionError(f"{module} is in no layer: add its package to LAYERS")


def _graph() -> dict[str, set[str]]:
    """module -> the modules it imports, leaving out its own parent packages (which import it in turn)."""
    return {
        module: {name for _, name in _imported(path) if name != module and not module.startswith(f"{name}.")}
        for module, path in MODULES.items()
    }


def test_every_import_goes_down_the_layers():
    upward = []
    for module, path in MODULES.items():
        rank = _layer(module)
        if rank is None:
            continue
        for line, name in _imported(path):
            target = _layer(name)
            if target is not None and target > rank:
                upward.append(f"{path.relative_to(SOURCE)}:{line} imports {name}")
    assert not upward, "\n".join(upward)


def test_no_import_loop():
    graph = _graph()
    state: dict[str, str] = {}
    loops = []

    def visit(module: str, trail: list[str]) -> None:
        state[module] = "open"
        for name in sorted(graph.get(module, ())):
            if state.get(name) == "open":
                loops.append(" -> ".join([*trail[trail.index(name) :], name]))
            elif name not in state:
                visit(name, [*trail, name])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not loops, "\n".join(loops)


def test_the_checks_see_a_loop_and_an_upward_import(tmp_path, monkeypatch):
    """The two tests above on a made-up package: envs importing algos is both a loop and upward."""
    (tmp_path / "envs").mkdir()
    (tmp_path / "algos").mkdir()
    (tmp_path / "envs" / "__init__.py").write_text("from robust_options.algos import thing\n")
    (tmp_path / "algos" / "__init__.py").write_text("def f():\n    import robust_options.envs\n")
    monkeypatch.setattr(sys.modules[__name__], "SOURCE", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "MODULES", _modules())
    with pytest.raises(AssertionError, match=re.escape("envs/__init__.py:1 imports robust_options.algos")):
        test_every_import_goes_down_the_layers()
    with pytest.raises(
        AssertionError, match=re.escape("robust_options.algos -> robust_options.envs -> robust_options.algos")
    ):
        test_no_import_loop()


@pytest.mark.parametrize("name", ["getclosurevars", "__closure__"])
def test_no_module_reads_a_closure(name):
    readers = [str(path.relative_to(SOURCE)) for path in MODULES.values() if name in path.read_text()]
    assert not readers

"""The committed benchmark results keep their layout (README.md, "Benchmarks").

``benchmarks/results/`` and ``benchmarks/investigations/results/`` hold folders only: one per
script, named after it (``bench_throughput.py`` writes ``throughput/``), with the latest result at
its top and earlier runs and variants in its ``history/``. Every latest report names the command
that made it, and that command's script is still in ``benchmarks/``. The paper's reproduction
sweeps (``reproduce/``), the suite beyond the paper (``suite/``) and the shipped models
(``models/``) have layouts of their own; any other folder not named after a script says what it
holds in a ``README.md``.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
ROOTS = [BENCHMARKS, BENCHMARKS / "investigations"]
OWN_LAYOUT = {"reproduce", "suite", "models"}
# A command, in backticks or at the start of a line (of a code block): `python [path/]script.py ...`
# or `robust-options ...`.
COMMAND = re.compile(r"(?:`|^)(?:python (?P<script>[^\s`]+\.py)|robust-options)(?=[\s`])", re.MULTILINE)


def _visible(folder: Path) -> list[Path]:
    """What ``folder`` holds, without hidden entries (an atomic write's temporary file, ``.DS_Store``)."""
    return sorted(path for path in folder.iterdir() if not path.name.startswith("."))


def _result_folders() -> list[Path]:
    return [
        folder
        for root in ROOTS
        if (root / "results").is_dir()
        for folder in _visible(root / "results")
        if folder.is_dir() and folder.name not in OWN_LAYOUT
    ]


def _scripts(root: Path) -> set[str]:
    """The results folder names the scripts of ``root`` write: ``bench_`` dropped, ``stability_study`` kept."""
    return {path.stem.removeprefix("bench_") for path in root.glob("*.py") if not path.name.startswith("_")}


@pytest.mark.parametrize("root", ROOTS, ids=lambda root: str(root.relative_to(BENCHMARKS.parent)))
def test_results_hold_folders_only(root):
    """A loose file at the top of a results folder belongs in its benchmark's folder (or its history/)."""
    results = root / "results"
    if not results.is_dir():
        pytest.skip(f"no {results}")
    loose = [path.name for path in _visible(results) if not path.is_dir()]
    assert not loose, f"loose files at the top of {results}: {loose}; move each into its benchmark's folder"


@pytest.mark.parametrize("folder", _result_folders(), ids=lambda folder: str(folder.relative_to(BENCHMARKS)))
def test_each_results_folder_is_a_script_s_latest_result_with_its_history(folder):
    root = folder.parent.parent
    named = folder.name in _scripts(root)
    assert named or (folder / "README.md").is_file(), (
        f"{folder} is named after no script of {root} (bench_{folder.name}.py) and has no README.md"
    )
    others = [path.name for path in _visible(folder) if path.is_dir() and path.name != "history"]
    assert not others, f"{folder} holds folders other than history/: {others}"
    reports = [path for path in _visible(folder) if path.suffix == ".md"]
    assert reports, f"{folder} holds no report (.md) at its top"
    for report in reports:
        commands = list(COMMAND.finditer(report.read_text()))
        assert commands, f"{report} names no command (`python SCRIPT.py ...` or `robust-options ...`)"
        for command in commands:
            script = command.group("script")
            if script is not None:
                found = list(BENCHMARKS.rglob(Path(script).name))
                assert found, f"{report} names {script}, which is no longer in benchmarks/"

"""Shared by the CLI tests: call ``robust_options.cli.main`` in this process and capture its output."""

from __future__ import annotations

from robust_options.cli import main


def run_cli(argv: list[str], capsys) -> tuple[int | str | None, str, str]:
    """Run ``main(argv)``; return (exit code, stdout, stderr) as pytest's ``capsys`` captured them."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err

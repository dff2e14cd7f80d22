"""The paper's experiments (Figures 3, 4 and 5) as specs, sweeps and summaries.

``robust-options reproduce rooms`` (or :func:`reproduce`) reads a spec (:mod:`.spec`: a shipped
experiment or a user's TOML file), plans one ordinary run folder per method, settings and seed
(:mod:`.sweep`), trains those not finished yet on local processes or a Ray cluster, and
aggregates the runs into the paper's panels and a summary (:mod:`.aggregate`). See
``docs/reproduce.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from robust_options.experiments.aggregate import METRICS, aggregate, summarise
from robust_options.experiments.spec import (
    EXPERIMENTS,
    SETTINGS,
    EvaluationSpec,
    ExperimentSpec,
    MethodSpec,
    SpecError,
    load_spec,
)
from robust_options.experiments.sweep import (
    BACKENDS,
    MANIFEST,
    PlannedRun,
    SweepResult,
    check_finished,
    execute_run,
    plan,
    run_sweep,
    write_manifest,
)

__all__ = [
    "BACKENDS",
    "EXPERIMENTS",
    "METRICS",
    "SETTINGS",
    "EvaluationSpec",
    "ExperimentSpec",
    "MethodSpec",
    "PlannedRun",
    "SpecError",
    "SweepResult",
    "aggregate",
    "execute_run",
    "load_spec",
    "plan",
    "reproduce",
    "run_sweep",
    "summarise",
]


def reproduce(
    experiment: str | Path,
    out: str | Path | None = None,
    *,
    methods: Sequence[str] | None = None,
    seeds: int | None = None,
    scale: float = 1.0,
    settings: str = "library",
    backend: str = "process",
    workers: int | None = None,
    ray_address: str | None = None,
    train: bool = True,
    command: Sequence[str] | None = None,
    echo: Callable[[str], None] | None = print,
    scale_step_hyperparameters: bool = False,
    threads: int | None = None,
) -> tuple[SweepResult, dict[str, Any]]:
    """Run an experiment's sweep into ``out`` and aggregate it; return the sweep's result and the summary.

    ``methods``, ``seeds``, ``scale``, ``settings``, ``scale_step_hyperparameters`` and ``threads``
    are :func:`~robust_options.experiments.sweep.plan`'s;
    ``backend``, ``workers`` and ``ray_address`` are :func:`~robust_options.experiments.sweep.run_sweep`'s.

    Args:
        experiment: ``"rooms"``, ``"f110"``, ``"rooms-ablation"`` or the path of a TOML spec.
        out: the sweep directory (default ``runs/reproduce-<experiment>``).
        train: ``False`` only aggregates what ``out`` holds (its ``sweep.json``); nothing is checked or trained.
        command: the command line recorded in each run.
        echo: where progress lines go.
    """
    spec = load_spec(experiment)
    out = Path(out) if out is not None else Path("runs") / f"reproduce-{spec.name}"
    if not train:
        return SweepResult(), aggregate(out)
    _check_sweep_folder(out)
    runs = plan(
        spec,
        out,
        methods=methods,
        seeds=seeds,
        scale=scale,
        settings=settings,
        command=command,
        scale_step_hyperparameters=scale_step_hyperparameters,
        threads=threads,
    )
    from robust_options.runs import run_status

    for run in runs:  # refuse a folder holding another run before anything is written
        if run_status(run.out) == "finished":
            check_finished(run)
    details = dict(
        settings=settings,
        scale=scale,
        scale_step_hyperparameters=scale_step_hyperparameters,
        budgets=[max(1, round(budget * scale)) for budget in spec.budgets],
        seeds=seeds or spec.seeds,
        methods=list(dict.fromkeys(run.method for run in runs)),
    )
    write_manifest(spec, runs, out, **details)
    try:
        result = run_sweep(runs, out, backend=backend, workers=workers, ray_address=ray_address, echo=echo)
    finally:
        # Another sweep into out (other --methods) may have rewritten sweep.json meanwhile, keeping
        # only the runs whose folders existed then: list this sweep's runs again, however far it got.
        write_manifest(spec, runs, out, **details)
    summary = aggregate(out)
    return result, summary


def _check_sweep_folder(out: Path) -> None:
    """Refuse an ``out`` that holds files but is no sweep's folder (no ``sweep.json``): its figure,
    summaries and logs would replace the user's files of those names."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {out} exists and is not a directory")
    if out.is_dir() and not (out / MANIFEST).is_file():
        # Run folders (runs/) planned into it by hand are a sweep's own; anything else is the user's.
        entries = sorted(path.name for path in out.iterdir() if path.name not in ("runs", ".sweep.lock"))
        if entries:
            shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
            raise ValueError(
                f"out: {out} holds files ({shown}) but no {MANIFEST}, so it is not a sweep's folder; "
                "choose another --out (an empty or new folder)"
            )

"""Learning curves in the paper's three panels, from :class:`~robust_options.eval.RobustEvalCallback` CSVs.

The panels (paper, Figures 2 and 3): probability of completing the whole task against the random
adversary, the same against the MCTS adversary, and the mean number of subtasks completed against
the MCTS adversary, each against environment steps, as mean +- standard deviation over seeds.

Runs of one method evaluated at the same steps are averaged step by step; runs evaluated at
different steps are linearly interpolated onto the union of their steps, inside the range that all
of them cover. The figure is drawn on a bare :class:`matplotlib.figure.Figure` rendered by the Agg
(raster) or vector backends, so no global pyplot state or display is touched.

The subtasks panel's y-axis runs from 0 to the task length (given, or read from the ``length`` of
a ``run.json`` beside a CSV, or from the length of a ``*_worst_task`` entry), so a flat curve sits
where it belongs. Methods differ in colour, line style and marker, and earlier methods are drawn
wider, so curves that coincide (two methods at success 1.0) stay visible.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robust_options._validation import positive_int

__all__ = [
    "PAPER_PANELS",
    "Curve",
    "Panel",
    "learning_curve_figure",
    "learning_curves",
    "load_eval_csv",
    "plot_learning_curves",
]


@dataclass(frozen=True)
class Panel:
    """One panel: the CSV column drawn, the y-axis label and the title."""

    column: str
    ylabel: str
    title: str


PAPER_PANELS: tuple[Panel, ...] = (
    Panel("random_success_rate", "P(complete task)", "Success vs random adversary"),
    Panel("mcts_success_rate", "P(complete task)", "Success vs MCTS adversary"),
    Panel("mcts_mean_subtasks_completed", "subtasks completed", "Subtasks completed vs MCTS adversary"),
)

_FORMATS = (".png", ".pdf", ".svg")
_LINESTYLES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "D", "v", "P")


#: what a figure's line and band show: the mean and +- one std, or the interquartile mean and its
#: 95% stratified-bootstrap interval (rliable's, :func:`robust_options.eval.stats.iqm_intervals`).
STATISTICS = ("mean", "iqm")


@dataclass(frozen=True)
class Curve:
    """A method's learning curve: ``mean`` and ``std`` over ``n_runs`` runs at each of ``steps``;
    ``runs`` holds each run's values there (``n_runs x len(steps)``)."""

    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n_runs: int
    runs: np.ndarray | None = None

    def band(self, statistic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(centre, low, high)`` of ``statistic`` (one of :data:`STATISTICS`) at each step."""
        if statistic == "iqm":
            from robust_options.eval.stats import iqm_intervals

            if self.runs is None:
                raise ValueError("statistic: 'iqm' needs the curve's runs")
            return iqm_intervals(self.runs)
        return self.mean, self.mean - self.std, self.mean + self.std


def load_eval_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read an evaluation CSV: column -> array (floats where the column is numeric), sorted by ``timesteps``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such evaluation CSV")
    import pandas as pd

    try:
        # Only an empty cell is missing (a task named "NA" stays a name); no column turns boolean.
        frame = pd.read_csv(path, keep_default_na=False, na_values=[""], true_values=[], false_values=[])
    except pd.errors.EmptyDataError:
        frame = pd.DataFrame()
    columns = [str(column) for column in frame.columns]
    if "timesteps" not in columns:
        raise ValueError(f"{path}: an evaluation CSV needs a 'timesteps' column, found {columns}")
    if frame.empty:
        raise ValueError(f"{path}: the evaluation CSV has no rows")
    frame = frame.sort_values("timesteps", kind="stable")
    return {
        column: frame[column].to_numpy(dtype=float)
        if pd.api.types.is_numeric_dtype(frame[column])
        else frame[column].fillna("").to_numpy(dtype=object)
        for column in columns
    }


def _as_table(run: str | Path | Mapping[str, Any]) -> dict[str, np.ndarray]:
    if isinstance(run, Mapping):
        if "timesteps" not in run:
            raise ValueError("a run given as a mapping needs a 'timesteps' entry")
        return {k: np.asarray(v) for k, v in run.items()}
    return load_eval_csv(run)


def _curve(tables: Sequence[dict[str, np.ndarray]], column: str) -> Curve | None:
    series = []
    for table in tables:
        if column not in table:
            continue
        steps = np.asarray(table["timesteps"], dtype=float)
        values = np.asarray(table[column], dtype=float)
        keep = np.isfinite(values)
        if keep.any():
            series.append((steps[keep], values[keep]))
    if not series:
        return None
    if all(len(s) == len(series[0][0]) and np.array_equal(s, series[0][0]) for s, _ in series):
        grid = series[0][0]
        stacked = np.stack([v for _, v in series])
    else:
        start = max(s[0] for s, _ in series)
        stop = min(s[-1] for s, _ in series)
        if start > stop:
            raise ValueError(f"{column}: the runs' evaluation steps do not overlap, so they cannot be averaged")
        grid = np.unique(np.concatenate([s[(s >= start) & (s <= stop)] for s, _ in series]))
        stacked = np.stack([np.interp(grid, s, v) for s, v in series])
    return Curve(steps=grid, mean=stacked.mean(axis=0), std=stacked.std(axis=0), n_runs=len(series), runs=stacked)


def learning_curves(runs: Mapping[str, Sequence[str | Path | Mapping[str, Any]]], column: str) -> dict[str, Curve]:
    """Per method, the mean and std over its runs of ``column`` against env steps.

    Args:
        runs: method label -> its runs (one per seed): CSV paths or already loaded tables.
        column: the CSV column, e.g. ``"mcts_success_rate"``.

    Methods whose runs lack the column are left out of the answer.
    """
    curves = {}
    for label, method_runs in _check_runs(runs).items():
        curve = _curve([_as_table(run) for run in method_runs], column)
        if curve is not None:
            curves[str(label)] = curve
    return curves


def _task_length(
    runs: Mapping[str, Sequence[Any]], tables: Mapping[str, Sequence[dict[str, np.ndarray]]]
) -> int | None:
    """The evaluation task length: from a ``run.json`` beside a CSV, else from a worst task's length."""
    for method_runs in runs.values():
        for run in method_runs:
            if isinstance(run, (str, Path)):
                path = Path(run).parent / "run.json"
                try:
                    length = json.loads(path.read_text()).get("eval", {}).get("length")
                except (OSError, ValueError, AttributeError):
                    continue
                if isinstance(length, int) and length >= 1:
                    return length
    for method_tables in tables.values():
        for table in method_tables:
            for column, values in table.items():
                if column.endswith("_worst_task") and len(values) and isinstance(values[0], str) and values[0]:
                    return values[0].count("-") + 1
    return None


def learning_curve_figure(
    runs: Mapping[str, Sequence[str | Path | Mapping[str, Any]]],
    *,
    panels: Sequence[Panel] = PAPER_PANELS,
    title: str | None = None,
    task_length: int | None = None,
    seed_lines: bool = False,
    statistic: str = "mean",
) -> Any:
    """The :class:`matplotlib.figure.Figure` that :func:`plot_learning_curves` saves (same arguments)."""
    from matplotlib.figure import Figure

    if not panels:
        raise ValueError("panels must name at least one panel")
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
    shown = "interquartile mean over runs, band: its 95% bootstrap interval" if statistic == "iqm" else "mean ± std"
    positive_int(task_length, "task_length", allow_none=True)
    runs = _check_runs(runs)
    tables = {label: [_as_table(run) for run in method_runs] for label, method_runs in runs.items()}
    if task_length is None:
        task_length = _task_length(runs, tables)
    figure = Figure(figsize=(4.6 * len(panels), 3.8), layout="constrained")
    axes = figure.subplots(1, len(panels), squeeze=False)[0]
    drawn = 0
    for axis, panel in zip(axes, panels):
        for index, (label, method_tables) in enumerate(tables.items()):
            curve = _curve(method_tables, panel.column)
            if curve is None:
                continue
            drawn += 1
            colour = f"C{index % 10}"
            centre, low, high = curve.band(statistic)
            axis.plot(
                curve.steps,
                centre,
                color=colour,
                label=f"{label} (n={curve.n_runs})",
                linestyle=_LINESTYLES[index % len(_LINESTYLES)],
                marker=_MARKERS[index % len(_MARKERS)],
                markevery=max(1, len(curve.steps) // 8),
                markersize=4,
                linewidth=max(1.0, 2.8 - 0.5 * index),  # earlier methods wider: coinciding curves show both
                zorder=2 + index,
            )
            axis.fill_between(curve.steps, low, high, color=colour, alpha=0.15, linewidth=0)
            if seed_lines:  # each run thinly under the mean: a dip of one seed shows as itself
                for table in method_tables:
                    if panel.column in table:
                        axis.plot(table["timesteps"], table[panel.column], color=colour, alpha=0.35, linewidth=0.6)
        if not axis.lines:
            axis.text(0.5, 0.5, f"no '{panel.column}' column", ha="center", va="center", transform=axis.transAxes)
        axis.set_title(panel.title, fontsize=10)
        axis.set_xlabel("environment steps")
        axis.set_ylabel(panel.ylabel)
        if panel.column.endswith("success_rate"):
            axis.set_ylim(-0.04, 1.04)
        else:
            # Counts of subtasks run from 0 to the task length, so a flat curve is drawn where it is.
            top = float(task_length) if task_length is not None else max(axis.get_ylim()[1], 1.0)
            axis.set_ylim(-0.04 * top, 1.04 * top)
            if task_length is not None and task_length <= 10:
                axis.set_yticks(range(task_length + 1))
        axis.grid(alpha=0.3)
        axis.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
    if drawn == 0:
        raise ValueError(f"none of the runs has any of the columns {[p.column for p in panels]}")
    handles, labels = [], []
    for axis in axes:
        for handle, label in zip(*axis.get_legend_handles_labels()):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    # Three to a row: six labels with seed counts in one row ran past a three-panel figure's edges.
    caption = f"line: {shown}" + ("; thin: each run" if seed_lines else "")
    figure.legend(
        handles,
        labels,
        loc="outside lower center",
        ncol=min(len(labels), 3),
        frameon=False,
        title=caption if statistic == "iqm" or seed_lines else None,
        title_fontsize="small",
    )
    if title:
        figure.suptitle(title)
    return figure


def plot_learning_curves(
    runs: Mapping[str, Sequence[str | Path | Mapping[str, Any]]],
    out: str | Path,
    *,
    panels: Sequence[Panel] = PAPER_PANELS,
    title: str | None = None,
    dpi: int = 150,
    task_length: int | None = None,
    seed_lines: bool = False,
    statistic: str = "mean",
) -> Path:
    """Draw the learning curves of several methods x seeds, one panel per metric.

    Args:
        runs: method label -> its runs (CSV paths from :class:`RobustEvalCallback`, or tables).
        out: the figure file; its suffix picks the format (``.png``, ``.pdf`` or ``.svg``).
        panels: what to draw (default: the paper's three panels).
        title: a figure title.
        dpi: resolution of raster output.
        task_length: the top of the subtasks panel (default: read from the runs, see the module docstring).
        seed_lines: also draw every run's own curve, thin, in its method's colour.
        statistic: ``"mean"`` (line: the mean over runs; band: +- one std) or ``"iqm"`` (line: the
            interquartile mean; band: its 95% stratified-bootstrap interval, rliable's).

    Returns the path written. A panel whose column no run has says so instead of a curve.
    """
    out = Path(out)
    if out.suffix.lower() not in _FORMATS:
        raise ValueError(f"out: the figure must end in one of {_FORMATS}, got {out.name!r}")
    figure = learning_curve_figure(
        runs, panels=panels, title=title, task_length=task_length, seed_lines=seed_lines, statistic=statistic
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=dpi)
    return out


def _check_runs(runs: Any) -> Mapping[str, Sequence[Any]]:
    if not isinstance(runs, Mapping) or not runs:
        raise ValueError("runs must map at least one method label to its runs")
    for label, method_runs in runs.items():
        if isinstance(method_runs, (str, Path)) or not method_runs:
            raise ValueError(f"runs[{label!r}] must be a non-empty sequence of runs (CSV paths or tables)")
    return runs

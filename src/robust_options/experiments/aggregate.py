"""Aggregation of a sweep: the paper's three panels, ``summary.json`` and ``summary.md``.

For every method (and settings) of a sweep, its seeds' ``eval.csv`` files give:

- ``figure.png`` and ``figure.pdf``: the paper's three panels (success against the random and the
  MCTS adversary, subtasks completed against MCTS) against env steps, the interquartile mean over
  seeds with its 95% bootstrap band, one line per method and every seed's own curve thin under it
  (drawn by :func:`robust_options.eval.plots.plot_learning_curves`);
- ``summary.json`` and ``summary.md``: per method and metric, the mean, the standard deviation
  (over seeds, ``ddof=0`` as in the figure), the number of seeds, and the interquartile mean with
  its 95% stratified-bootstrap interval (rliable's, :func:`robust_options.eval.stats.iqm_intervals`),
  at each of the spec's budgets and at the end of training.

They also hold, per method and seed, how robust its learning was against the MCTS adversary
(:func:`robustness`): the first evaluation reaching ``ROBUST_THRESHOLD`` (0.9), the worst
evaluation after it and the share of evaluations after it at or above the threshold, and the mean
over a late window (the last half of the run's step budget), so that no headline rests on one end
point; the figure draws every seed's own curve under the mean.

A run's value at a budget is its learning curve linearly interpolated at that many env steps (the
figure's rule), and is missing if the run's evaluations do not reach the budget; its value at the
end is its last evaluation. Missing evaluations (a run never started, an empty or absent
``eval.csv``, an empty cell for an adversary that was not evaluated) are left out, and ``n`` says
how many seeds each number rests on; the seeds left out are listed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robust_options._io import json_data, write_report
from robust_options.eval.plots import PAPER_PANELS, load_eval_csv, plot_learning_curves
from robust_options.eval.stats import BOOTSTRAP_REPS, iqm_interval
from robust_options.experiments.sweep import read_manifest

__all__ = ["METRICS", "ROBUST_THRESHOLD", "aggregate", "metric_at", "read_curve", "robustness", "summarise"]

#: the summarised metrics: the eval.csv columns of the paper's three panels.
METRICS: tuple[str, ...] = tuple(panel.column for panel in PAPER_PANELS)
#: success against MCTS that counts as robust in :func:`robustness`.
ROBUST_THRESHOLD = 0.9
ROBUST_METRIC = "mcts_success_rate"


def _finite_series(curve: Mapping[str, np.ndarray] | None, metric: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(steps, values)`` of ``metric`` where it is finite; ``None`` without the curve or the column."""
    if curve is None or metric not in curve:
        return None
    steps = np.asarray(curve["timesteps"], dtype=float)
    values = np.asarray(curve[metric], dtype=float)
    finite = np.isfinite(values)
    return steps[finite], values[finite]


def robustness(
    curve: Mapping[str, np.ndarray] | None,
    budget: int,
    metric: str = ROBUST_METRIC,
    threshold: float = ROBUST_THRESHOLD,
) -> dict[str, Any] | None:
    """How one run's ``metric`` held: reaching ``threshold``, and the late window ``[budget / 2, budget]``.

    Returns ``{"first_reaching", "worst_after_reaching", "share_after_reaching", "late_mean",
    "late_evaluations"}`` (the first three ``None`` where the run never reached the threshold;
    ``late_mean`` ``None`` without an evaluation in the window), or ``None`` without a curve.
    """
    series = _finite_series(curve, metric)
    if series is None:
        return None
    steps, values = series
    reached = np.flatnonzero(values >= threshold)
    late = values[(steps >= budget / 2) & (steps <= budget)]
    after = values[reached[0] :] if len(reached) else None
    return {
        "first_reaching": int(steps[reached[0]]) if len(reached) else None,
        "worst_after_reaching": None if after is None else float(after.min()),
        "share_after_reaching": None if after is None else float((after >= threshold).mean()),
        "late_mean": float(late.mean()) if len(late) else None,
        "late_evaluations": len(late),
    }


def read_curve(path: str | Path) -> dict[str, np.ndarray] | None:
    """A run's ``eval.csv`` as columns sorted by ``timesteps``, one row per step (the last one kept).

    ``None`` where the file is absent or has no rows. A resumed run may have repeated an
    evaluation step; the row written last wins.
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        table = load_eval_csv(path)
    except ValueError:
        return None
    steps = table["timesteps"]
    # load_eval_csv sorts stably, so among equal steps the last row of the file comes last.
    keep = np.append(steps[1:] != steps[:-1], True)
    return {column: values[keep] for column, values in table.items()}


def metric_at(curve: Mapping[str, np.ndarray] | None, metric: str, budget: int | None) -> float | None:
    """``metric`` of one run at ``budget`` env steps (interpolated), or at its last evaluation (``None``).

    ``None`` where the run has no finite value of ``metric`` there.
    """
    series = _finite_series(curve, metric)
    if series is None:
        return None
    steps, values = series
    if len(values) == 0:
        return None
    if budget is None:
        return float(values[-1])
    if not steps[0] <= budget <= steps[-1]:
        return None
    return float(np.interp(budget, steps, values))


def _statistics(values: Mapping[int, float | None], *, iqm: bool = True) -> dict[str, Any]:
    """Over the seeds with a value: mean, std, n and, with ``iqm``, rliable's interquartile mean and
    95% interval (:func:`robust_options.eval.stats.iqm_interval`, the values in seed order)."""
    present = {seed: v for seed, v in values.items() if v is not None}
    data = np.array(list(present.values()), dtype=float)
    point, interval = None, None
    if iqm and present:
        point, low, high = iqm_interval([present[seed] for seed in sorted(present)])
        interval = [low, high]
    return {
        "mean": float(data.mean()) if len(data) else None,
        "std": float(data.std()) if len(data) else None,
        "iqm": point,
        "iqm_ci": interval,
        "n": len(data),
        "seeds": sorted(present),
        "missing_seeds": sorted(seed for seed in values if values[seed] is None),
    }


def summarise(
    curves: Mapping[str, Mapping[int, Mapping[str, np.ndarray] | None]],
    budgets: Sequence[int] = (),
    metrics: Sequence[str] = METRICS,
) -> dict[str, Any]:
    """Per method: mean, std and n over seeds of each metric, at each budget and at the end.

    Args:
        curves: method -> seed -> its curve (:func:`read_curve`; ``None`` for a run without one).
        budgets: env steps to report at, besides the end.
        metrics: eval.csv columns.

    Returns ``{method: {"budgets": {budget: {metric: stats}}, "final": {metric: stats, "timesteps":
    stats}}}`` where stats is ``{"mean", "std", "iqm", "iqm_ci", "n", "seeds", "missing_seeds"}``
    (``None`` when no seed has the value): ``iqm`` is the interquartile mean over seeds and
    ``iqm_ci`` its 95% stratified-bootstrap interval, as rliable computes them.
    """
    summary: dict[str, Any] = {}
    for method, by_seed in curves.items():
        at_budgets = {
            str(budget): {
                metric: _statistics({s: metric_at(c, metric, budget) for s, c in by_seed.items()}) for metric in metrics
            }
            for budget in budgets
        }
        final = {metric: _statistics({s: metric_at(c, metric, None) for s, c in by_seed.items()}) for metric in metrics}
        # Where the runs ended: no IQM.
        final["timesteps"] = _statistics({s: metric_at(c, "timesteps", None) for s, c in by_seed.items()}, iqm=False)
        summary[method] = {"budgets": at_budgets, "final": final}
    return summary


def _figure_groups(
    curves: Mapping[str, Mapping[int, Mapping[str, np.ndarray] | None]],
    finished: Mapping[str, set[int]],
) -> tuple[dict[str, list[Mapping[str, np.ndarray]]], dict[str, list[int]]]:
    """Per label, the runs drawn: the finished ones, and those whose evaluations reach the method's furthest step.

    The figure averages a method's seeds over the steps they all cover, so a seed still training
    (or interrupted) would cut every other seed's curve short; it is left out of the figure (and
    named in the summary) until it catches up. The summary's tables count it where it has values.
    A finished run is always drawn: AROSAC, DAGGER and NAIVE end at their last iteration's end,
    a little past the budget and not at the same step for every seed.
    """
    groups: dict[str, list[Mapping[str, np.ndarray]]] = {}
    left_out: dict[str, list[int]] = {}
    for label, by_seed in curves.items():
        present = {seed: curve for seed, curve in by_seed.items() if curve is not None}
        if not present:
            continue
        furthest = max(float(curve["timesteps"][-1]) for curve in present.values())
        done = finished.get(label, set())
        behind = sorted(
            seed for seed, curve in present.items() if float(curve["timesteps"][-1]) < furthest and seed not in done
        )
        groups[label] = [curve for seed, curve in present.items() if seed not in behind]
        if behind:
            left_out[label] = behind
    return groups, left_out


def _robustness_over_seeds(seeds: Mapping[str, dict[str, Any] | None]) -> dict[str, Any]:
    """Over a method's seeds: the late window's mean ± std, how many reached the threshold, the worst after."""
    runs = [value for value in seeds.values() if value is not None]
    late = {seed: value["late_mean"] if value else None for seed, value in seeds.items()}
    reached = [value for value in runs if value["first_reaching"] is not None]
    return {
        "late_mean": _statistics({int(seed): value for seed, value in late.items()}),
        "seeds_reaching": len(reached),
        "seeds_evaluated": len(runs),
        "worst_after_reaching": min((value["worst_after_reaching"] for value in reached), default=None),
    }


def _run_state_and_code(folder: Path) -> tuple[str, str]:
    """A run's status from its ``run.json`` (``absent``, ``unreadable``) and the code that trained it.

    The code is the commit (``+changes`` where the tree differed), or ``unrecorded``.
    """
    path = folder / "run.json"
    if not path.is_file():
        return "absent", "unrecorded"
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError:
        return "unreadable", "unrecorded"
    code = record.get("code") or {}
    commit = "unrecorded" if not code.get("commit") else code["commit"][:12] + ("+changes" if code.get("dirty") else "")
    return str(record.get("status", "running")), commit


def _two(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _format(stats: Mapping[str, Any], digits: int = 2) -> str:
    if stats["mean"] is None:
        return "-"
    return f"{stats['mean']:.{digits}f} ± {stats['std']:.{digits}f} (n={stats['n']})"


def _format_iqm(stats: Mapping[str, Any], digits: int = 2) -> str:
    if stats["iqm"] is None:
        return "-"
    low, high = stats["iqm_ci"]
    return f"{stats['iqm']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _steps(value: float) -> str:
    if value >= 1_000_000 and value % 1_000_000 == 0:
        return f"{value / 1_000_000:g}M"
    if value >= 1000 and value % 1000 == 0:
        return f"{value / 1000:g}k"
    return f"{value:g}"


def _settings(settings: Sequence[str]) -> str:
    named = " and ".join(f"`{name}`" for name in settings) or "none (no runs)"
    if len(settings) > 1:
        return f"settings {named} (\"(paper settings)\" in a method's name marks the authors' conditions)"
    return f"settings {named}"


def _markdown(report: Mapping[str, Any]) -> str:
    budgets = report["budgets"]
    names = {
        "random_success_rate": "success vs random",
        "mcts_success_rate": "success vs MCTS",
        "mcts_mean_subtasks_completed": "subtasks completed vs MCTS",
    }
    lines = [f"# {report.get('title') or report['experiment']}", ""]
    lines.append(
        f"Env `{report['env_id']}`, {_settings(report['settings'])}, scale {report.get('scale')}"
        f"{' (the budget and the step hyperparameters)' if report.get('scale_step_hyperparameters') else ''}; "
        "mean ± std over seeds (ddof 0), n = seeds with that value, and the interquartile mean (IQM) "
        f"with its 95% percentile interval from {BOOTSTRAP_REPS:,} stratified-bootstrap resamples of the "
        "seeds (rliable); values at a budget are each run's learning curve interpolated there, `end` "
        "is each run's last evaluation."
    )
    if report.get("code"):
        described = ", ".join(
            f"`{code}` ({count} runs)" if code != "unrecorded" else f"unrecorded ({count} runs)"
            for code, count in report["code"].items()
        )
        lines += ["", f"Code (the commit that trained each run, from its `run.json`): {described}."]
    lines.append("")
    lines.append("| method | runs | finished | mean steps at end |")
    lines.append("|---|---|---|---|")
    for key, method in report["methods"].items():
        states = method["runs"].values()
        finished = sum(state == "finished" for state in states)
        timesteps = method["final"]["timesteps"]
        end = "-" if timesteps["mean"] is None else f"{timesteps['mean']:.0f}"
        lines.append(f"| {method['label']} (`{key}`) | {len(states)} | {finished} | {end} |")
    for metric in report["metrics"]:
        lines += ["", f"## {names.get(metric, metric)}", ""]
        header = [_steps(b) for b in budgets] + ["end"]
        lines.append("| method | " + " | ".join(header) + " |")
        lines.append("|---" * (len(header) + 1) + "|")
        for method in report["methods"].values():
            cells = [_format(method["budgets"][str(b)][metric]) for b in budgets] + [_format(method["final"][metric])]
            lines.append(f"| {method['label']} | " + " | ".join(cells) + " |")
        lines += ["", f"IQM over seeds [95% stratified-bootstrap interval], {names.get(metric, metric)}:", ""]
        lines.append("| method | " + " | ".join(header) + " |")
        lines.append("|---" * (len(header) + 1) + "|")
        for method in report["methods"].values():
            cells = [_format_iqm(method["budgets"][str(b)][metric]) for b in budgets]
            lines.append(f"| {method['label']} | " + " | ".join([*cells, _format_iqm(method["final"][metric])]) + " |")
    lines += ["", f"## Robustness: success vs MCTS, threshold {ROBUST_THRESHOLD}", ""]
    lines.append(
        "Per seed: the first evaluation at or above the threshold, the worst evaluation from then on and "
        "the share of those at or above it, and the mean over the late window (the last half of the "
        "run's step budget)."
    )
    lines += [
        "",
        "| method | seed | first reaching | worst after | share after | late mean |",
        "|---|---|---|---|---|---|",
    ]
    for method in report["methods"].values():
        for seed, value in method["robustness"]["seeds"].items():
            if value is None:
                lines.append(f"| {method['label']} | {seed} | - | - | - | - |")
                continue
            first = "never" if value["first_reaching"] is None else _steps(value["first_reaching"])
            cells = [_two(value[key]) for key in ("worst_after_reaching", "share_after_reaching", "late_mean")]
            lines.append(f"| {method['label']} | {seed} | {first} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| method | late mean over seeds | its IQM [95% interval] | seeds reaching | worst after reaching, any seed |",
    ]
    lines.append("|---|---|---|---|---|")
    for method in report["methods"].values():
        summary = method["robustness"]
        lines.append(
            f"| {method['label']} | {_format(summary['late_mean'])} | {_format_iqm(summary['late_mean'])} | "
            f"{summary['seeds_reaching']} of {summary['seeds_evaluated']} | {_two(summary['worst_after_reaching'])} |"
        )
    missing = [
        f"- {method['label']}: seeds {stats['missing_seeds']} have no value at the end"
        for method in report["methods"].values()
        for stats in [method["final"][report["metrics"][0]]]
        if stats["missing_seeds"]
    ]
    if missing:
        lines += ["", "## Missing evaluations", "", *missing]
    for label, seeds in (report.get("figure_left_out") or {}).items():
        lines.append(f"- {label}: seeds {seeds} are behind the method's furthest evaluation and left out of the figure")
    if report.get("figure_note"):
        lines += ["", report["figure_note"]]
    return "\n".join(lines) + "\n"


def aggregate(out: str | Path, *, budgets: Sequence[int] | None = None, figure: bool = True) -> dict[str, Any]:
    """Aggregate the sweep in ``out`` (its ``sweep.json``) into figures and summaries there; return the summary.

    Args:
        out: a sweep directory (written by :func:`~robust_options.experiments.reproduce`).
        budgets: env steps to report at (default: the sweep's, i.e. the spec's scaled by ``--scale``).
        figure: also draw ``figure.png`` and ``figure.pdf``.
    """
    out = Path(out)
    manifest_path = out / "sweep.json"
    if not manifest_path.is_file():
        raise ValueError(f"out: {out} has no sweep.json (is it a directory written by 'robust-options reproduce'?)")
    manifest = read_manifest(manifest_path)
    budgets = list(manifest.get("budgets") or []) if budgets is None else list(budgets)
    methods: dict[str, dict[str, Any]] = {}
    curves: dict[str, dict[int, Any]] = {}
    codes: dict[str, int] = {}  # the code that trained the runs -> how many
    for run in manifest["runs"]:
        folder = out / run["folder"]
        method = methods.setdefault(
            run["key"],
            {
                "label": run["label"],
                "method": run["method"],
                "algo": run["algo"],
                "settings": run["settings"],
                "runs": {},
            },
        )
        state, code = _run_state_and_code(folder)
        method["runs"][str(run["seed"])] = state
        codes[code] = codes.get(code, 0) + 1
        curves.setdefault(run["key"], {})[int(run["seed"])] = read_curve(folder / "eval.csv")
    statistics = summarise(curves, budgets)
    for key, method in methods.items():
        method.update(statistics[key])
    for run in manifest["runs"]:
        per_seed = methods[run["key"]].setdefault("robustness", {"seeds": {}})["seeds"]
        curve = curves[run["key"]][int(run["seed"])]
        # The run's budget (a manifest without one: its furthest evaluation).
        budget = run.get("steps") or (int(curve["timesteps"][-1]) if curve is not None else 0)
        per_seed[str(run["seed"])] = robustness(curve, int(budget))
    for method in methods.values():
        method["robustness"].update(_robustness_over_seeds(method["robustness"]["seeds"]))
    report: dict[str, Any] = {
        "experiment": manifest["experiment"],
        "out": str(out),
        "title": manifest.get("title"),
        "env_id": manifest.get("env_id"),
        # The runs' own settings: the manifest's entry is only the last sweep's, and a directory
        # can hold sweeps of both (`--settings library`, then `--settings paper`).
        "settings": sorted({run["settings"] for run in manifest["runs"]}),
        "scale": manifest.get("scale"),
        # Sweeps from before the option scaled the step hyperparameters with the budget.
        "scale_step_hyperparameters": bool(manifest.get("scale_step_hyperparameters", manifest.get("scale", 1) != 1)),
        "budgets": budgets,
        "metrics": list(METRICS),
        "std": "population standard deviation over seeds (ddof=0)",
        "methods": methods,
        "code": dict(sorted(codes.items())),
    }
    if figure:
        finished = {
            methods[key]["label"]: {int(seed) for seed, state in methods[key]["runs"].items() if state == "finished"}
            for key in curves
        }
        groups, left_out = _figure_groups({methods[key]["label"]: by_seed for key, by_seed in curves.items()}, finished)
        if left_out:
            report["figure_left_out"] = left_out
        if groups:
            title = manifest.get("title") or manifest["experiment"]
            report["figures"] = []
            for suffix in (".png", ".pdf"):
                try:
                    path = plot_learning_curves(
                        groups, out / f"figure{suffix}", title=title, seed_lines=True, statistic="iqm"
                    )
                except ValueError as error:
                    report["figure_note"] = f"No figure: {error}."
                    break
                report["figures"].append(path.name)
        else:
            report["figure_note"] = "No figure: no run has written an evaluation yet."
    write_report(out / "summary", json_data(report), _markdown(report))
    return report

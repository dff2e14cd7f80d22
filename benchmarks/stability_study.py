"""The stability study's table (issue 28): per method and seed of a ROSAC sweep, how robust its learning was.

For every run of a ``robust-options reproduce`` sweep directory (``DIR/sweep.json``), from its
``eval.csv``, ``run.json``, ``logs/progress*.csv`` and final model:

* against the MCTS adversary: the first evaluation reaching 0.9, the worst evaluation after it and
  the share of those at or above 0.9, and the mean over the late window (the last half of the run's
  env-step budget): :func:`robust_options.experiments.aggregate.robustness`;
* the same late mean at **equal gradient updates**: over the evaluations whose update count lies in
  the last half of ``U``, the smallest final update count of the runs compared (so a schedule with
  K times fewer updates per env step is compared where the others had made as many);
* the final model's exhaustive worst task (all tasks of the evaluation length, ``--episodes`` each;
  computed once and kept as the run's ``evaluation_exhaustive.json``);
* gradient updates per env step and env steps per second of wall-clock (evaluations included).

    python benchmarks/stability_study.py /work/sweeps/rooms-stability --name stability_rooms

writes ``results/stability_study/NAME.{json,md}`` (with the machine it ran on) and prints the Markdown.
With ``--diagnostics DIR`` it also writes, per run, ``DIR/<method>_seed<k>.csv``: the training
diagnostics of its SB3 logs (docs/rosac.md, "Logged keys") every ``--every`` env steps, the
evidence behind docs/rosac.md's "Stability" in a form small enough to commit.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from robust_options._io import atomic_write, write_report
from robust_options.eval.rollouts import jsonable
from robust_options.experiments.aggregate import read_curve, robustness

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _machine import machine  # noqa: E402

RESULTS = HERE / "results" / "stability_study"


def update_counts(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(env steps, gradient updates)`` as the run's SB3 logs recorded them (resumed runs' files joined)."""
    steps, updates = [], []
    for path in sorted((run_dir / "logs").glob("progress*.csv")):
        with path.open(newline="") as handle:
            for row in csv.DictReader(handle):
                if row.get("train/n_updates") and row.get("time/total_timesteps"):
                    steps.append(float(row["time/total_timesteps"]))
                    updates.append(float(row["train/n_updates"]))
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], np.asarray(updates)[order]


DIAGNOSTIC_PREFIXES = ("train/", "rollout/completions/", "rollout/ep_len_mean", "rollout/ep_rew_mean")


def write_diagnostics(run_dir: Path, path: Path, every: int) -> int:
    """The run's logged diagnostics, a row per ``every`` env steps (the first past each), 5 digits; rows written."""
    rows: list[dict[str, str]] = []
    for log in sorted((run_dir / "logs").glob("progress*.csv")):
        with log.open(newline="") as handle:
            rows += [row for row in csv.DictReader(handle) if row.get("train/q_abs_max")]
    rows.sort(key=lambda row: float(row["time/total_timesteps"]))
    kept, next_step = [], 0.0
    for row in rows:
        if float(row["time/total_timesteps"]) >= next_step:
            kept.append(row)
            next_step = (float(row["time/total_timesteps"]) // every + 1) * every
    if not kept:
        return 0
    logged = {key for row in kept for key in row if key.startswith(DIAGNOSTIC_PREFIXES) and "/n_updates" not in key}
    columns = ["time/total_timesteps", *sorted(logged)]
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows({key: _short(row.get(key, "")) for key in columns} for row in kept)
    return len(kept)


def _short(text: str) -> str:
    try:
        return f"{float(text):.5g}"
    except ValueError:
        return text


def exhaustive_worst(run_dir: Path, episodes: int) -> float | None:
    """The final model's exhaustive worst-task success (evaluated once, then read from the run folder)."""
    path = run_dir / "evaluation_exhaustive.json"
    if not path.is_file():
        if not (run_dir / "model.zip").is_file():
            return None
        command = ["robust-options", "evaluate", str(run_dir), "--adversary", "exhaustive"]
        subprocess.run([*command, "--episodes", str(episodes), "--no-progress"], check=True, capture_output=True)
    return float(json.loads(path.read_text())["worst_task_success_rate"])


def study(sweep: Path, episodes: int) -> dict[str, Any]:
    """Every run's row and each method's summary (see the module docstring)."""
    manifest = json.loads((sweep / "sweep.json").read_text())
    rows = []
    for run in manifest["runs"]:
        folder = sweep / run["folder"]
        record = json.loads((folder / "run.json").read_text()) if (folder / "run.json").is_file() else {}
        if record.get("status") != "finished":
            continue
        curve = read_curve(folder / "eval.csv")
        steps, updates = update_counts(folder)
        row: dict[str, Any] = {"method": run["key"], "label": run["label"], "seed": run["seed"]}
        row.update(robustness(curve, int(run["steps"])) or {})
        row["curve"] = curve
        row["updates"] = np.interp(curve["timesteps"], steps, updates) if curve is not None and len(steps) else None
        row["updates_per_step"] = float(updates[-1] / steps[-1]) if len(steps) else None
        row["final_updates"] = float(updates[-1]) if len(steps) else None
        row["steps_per_s"] = record["num_timesteps"] / record["wall_time_s"] if record.get("wall_time_s") else None
        row["exhaustive_worst"] = exhaustive_worst(folder, episodes)
        rows.append(row)
    finals = [row["final_updates"] for row in rows if row["final_updates"]]
    budget = min(finals) if finals else 0.0
    for row in rows:
        curve, updates = row.pop("curve"), row.pop("updates")
        window = None if updates is None else (updates >= budget / 2) & (updates <= budget)
        values = None if window is None or curve is None else curve["mcts_success_rate"][window]
        row["late_mean_equal_updates"] = float(np.nanmean(values)) if values is not None and len(values) else None
    methods: dict[str, Any] = {}
    for row in rows:
        methods.setdefault(row["method"], {"label": row["label"], "seeds": []})["seeds"].append(row)
    for method in methods.values():
        seeds = method["seeds"]
        late = [r["late_mean"] for r in seeds if r["late_mean"] is not None]
        method["late_mean"] = (float(np.mean(late)), float(np.std(late))) if late else None
        method["seeds_reaching"] = sum(r["first_reaching"] is not None for r in seeds)
    return {"sweep": str(sweep), "update_budget": budget, "methods": methods, "machine": machine()}


def _cell(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return f"{value / 1000:g}k"
    return f"{value:.{digits}f}"


def markdown(result: dict[str, Any], command: str) -> str:
    """The study table and the per-method summary."""
    described = ", ".join(f"{key} {value}" for key, value in result["machine"].items())
    lines = ["# ROSAC stability study", "", f"`{command}`; machine: {described}.", ""]
    lines.append(
        "Success against MCTS: first evaluation >= 0.9, the worst and the share >= 0.9 after it, the mean "
        "over the last half of the env-step budget, and over the evaluations in the last half of "
        f"{result['update_budget']:.0f} gradient updates (the fewest any run made); the final model's "
        "exhaustive worst task; updates per env step; env steps per second (evaluations included)."
    )
    lines += [
        "",
        "| method | seed | first >= 0.9 | worst after | share >= 0.9 after | late mean (steps) "
        "| late mean (updates) | exhaustive worst | updates / step | steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method in result["methods"].values():
        for row in method["seeds"]:
            first = "never" if row["first_reaching"] is None else _cell(int(row["first_reaching"]))
            cells = [
                first,
                _cell(row["worst_after_reaching"]),
                _cell(row["share_after_reaching"]),
                _cell(row["late_mean"]),
                _cell(row["late_mean_equal_updates"]),
                _cell(row["exhaustive_worst"]),
                _cell(row["updates_per_step"]),
                _cell(row["steps_per_s"], 0),
            ]
            lines.append(f"| `{row['method']}` | {row['seed']} | " + " | ".join(cells) + " |")
    lines += ["", "| method | seeds | reaching 0.9 | late mean (steps), mean ± std |", "|---|---|---|---|"]
    for key, method in result["methods"].items():
        late = "-" if method["late_mean"] is None else f"{method['late_mean'][0]:.2f} ± {method['late_mean'][1]:.2f}"
        name = f"`{key}`: {method['label']}"
        lines.append(f"| {name} | {len(method['seeds'])} | {method['seeds_reaching']} | {late} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep", type=Path, help="a reproduce sweep directory")
    parser.add_argument("--episodes", type=int, default=20, help="exhaustive episodes per task (20)")
    parser.add_argument("--name", default="stability_rooms", help="results/stability_study/NAME.{json,md}")
    parser.add_argument("--diagnostics", type=Path, default=None, help="write each run's diagnostics here")
    parser.add_argument("--every", type=int, default=2000, help="env steps between diagnostics rows (2000)")
    args = parser.parse_args()
    command = "python benchmarks/stability_study.py " + " ".join(sys.argv[1:])
    if args.diagnostics is not None:
        manifest = json.loads((args.sweep / "sweep.json").read_text())
        for run in manifest["runs"]:
            folder = args.sweep / run["folder"]
            if (folder / "logs").is_dir():
                write_diagnostics(folder, args.diagnostics / f"{run['key']}_seed{run['seed']}.csv", args.every)
    result = study(args.sweep, args.episodes)
    text = markdown(result, command)
    write_report(RESULTS / args.name, jsonable({**result, "command": command}), text)
    print(text)


if __name__ == "__main__":
    main()

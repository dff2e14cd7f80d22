"""Diagnose F1/10th options: where they crash, after which segment, and what their values predicted.

For a ROSAC (or ROSAC_a) model on ``RobustF110-v0`` this script measures, with deterministic actions:

* **pairs**: for every (preceding, current) segment pair, tasks ``[preceding, current]`` from the
  preceding segment's start distribution: how often the current segment is completed, crashed in, or
  timed out, once the car arrives from that preceding segment (and how often the preceding one fails);
* **long tasks** against the uniform random adversary (``--length`` segments, as the paper's
  evaluation): per segment, attempts, completions, crashes and time-outs, the crash points in the
  segment's frame (the plot, coloured by the preceding segment), and at every jump the value estimate
  ``V~(jump(s), s')`` (the soft value ROSAC's target and exploration adversary use) of the chosen next
  segment, split by whether that next segment was then completed. Values that do not separate the
  two show the critic does not foresee the failures; ``argmin`` of the values is the segment ROSAC
  believes hardest, shown beside the segment that fails most.

It writes ``<out>.json``, ``<out>.md`` and ``<out>.png`` (five panels: each segment's walls, completion
region and crash points); ``--out`` defaults to ``investigations/results/diagnose_f110/f110_diagnosis``.
Example (a few minutes on one core):

    python benchmarks/investigations/diagnose_f110.py benchmarks/results/models/f110_rosac_seed0.zip \\
        --episodes 200 --pair-episodes 40
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import atomic_write, write_report
from robust_options.algos.rosac import ROSAC
from robust_options.envs.f110.segments import F110_SUBTASKS, SEGMENTS

ENV_ID = "RobustF110-v0"
RESULTS = Path(__file__).resolve().parent / "results" / "diagnose_f110"


def _outcome(info: dict[str, Any], terminated: bool, truncated: bool) -> str | None:
    """``"crash"``, ``"timeout"`` or ``None`` (still driving) for the step that produced ``info``."""
    if info.get("crashed"):
        return "crash"
    if truncated and not terminated:
        return "timeout"
    return None


def run_episode(model: Any, env: gym.Env, seed: int, options: dict[str, Any]) -> dict[str, Any]:
    """One deterministic episode; returns its segments with their fate, crash point and jump values.

    ``model`` is a ROSAC model, or anything with its ``predict``, ``ent_coef_values()`` and
    ``policy.candidate_values``.
    """
    unwrapped: Any = env.unwrapped
    obs, _ = env.reset(seed=seed, options=options)
    ent_coef = model.ent_coef_values()
    generator = th.Generator().manual_seed(seed)
    segments: list[dict[str, Any]] = [{"subtask": int(obs["subtask"]), "previous": None}]
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        current = segments[-1]
        if info["subtask_completed"]:
            current["fate"] = "complete"
            nxt = info.get("next_subtask")
            if nxt is not None:
                values = model.policy.candidate_values(info["candidate_observations"], ent_coef, generator)
                current["next_values"] = [float(v) for v in values]
                segments.append(
                    {"subtask": int(nxt), "previous": current["subtask"], "value_on_entry": float(values[nxt])}
                )
        fate = _outcome(info, terminated, truncated)
        if fate is not None:
            current["fate"] = fate
            if fate == "crash":
                current["crash_point"] = [float(unwrapped.state[0]), float(unwrapped.state[1])]
        if terminated or truncated:
            return {"success": bool(info.get("is_success", False)), "segments": segments}


def pair_table(model: Any, env: gym.Env, episodes: int, seed: int) -> dict[str, dict[str, Any]]:
    """Fate of the current segment after each preceding one (tasks of two segments)."""
    table: dict[str, dict[str, Any]] = {}
    k = len(F110_SUBTASKS)
    for p in range(k):
        for c in range(k):
            counts: dict[str, int] = defaultdict(int)
            for e in range(episodes):
                episode = run_episode(model, env, seed + 1000 * (p * k + c) + e, {"task": [p, c]})
                first = episode["segments"][0]
                if first.get("fate") != "complete":
                    counts["preceding_failed"] += 1
                    continue
                counts[episode["segments"][1].get("fate", "timeout")] += 1
            arrived = episodes - counts["preceding_failed"]
            table[f"{F110_SUBTASKS[p]}->{F110_SUBTASKS[c]}"] = {
                "episodes": episodes,
                "preceding_failed": counts["preceding_failed"],
                "arrived": arrived,
                "complete": counts["complete"],
                "crash": counts["crash"],
                "timeout": counts["timeout"],
                "completion_rate": counts["complete"] / arrived if arrived else None,
            }
    return table


def long_task_stats(model: Any, env: gym.Env, episodes: int, length: int, seed: int) -> dict[str, Any]:
    """Per-segment fates, crash points and jump values over ``episodes`` random-adversary tasks."""
    per_segment = {name: defaultdict(int) for name in F110_SUBTASKS}
    crash_points: dict[str, list[tuple[float, float, int | None]]] = {name: [] for name in F110_SUBTASKS}
    values: dict[str, list[float]] = {"complete": [], "crash": [], "timeout": []}
    argmin_counts = np.zeros(len(F110_SUBTASKS), dtype=int)
    successes, completed = 0, []
    for e in range(episodes):
        episode = run_episode(model, env, seed + e, {"max_subtasks": length})
        successes += episode["success"]
        segs = episode["segments"]
        completed.append(sum(s.get("fate") == "complete" for s in segs))
        for s in segs:
            name = F110_SUBTASKS[s["subtask"]]
            fate = s.get("fate", "timeout")
            per_segment[name]["attempts"] += 1
            per_segment[name][fate] += 1
            if fate == "crash":
                x, y = s["crash_point"]
                crash_points[name].append((x, y, s["previous"]))
            if "value_on_entry" in s:
                values[fate].append(s["value_on_entry"])
            if "next_values" in s:
                argmin_counts[int(np.argmin(s["next_values"]))] += 1
    segments = {}
    for name, c in per_segment.items():
        attempts = c["attempts"]
        segments[name] = {
            "attempts": attempts,
            "complete": c["complete"],
            "crash": c["crash"],
            "timeout": c["timeout"],
            "completion_rate": c["complete"] / attempts if attempts else None,
            "crash_rate": c["crash"] / attempts if attempts else None,
        }
    return {
        "episodes": episodes,
        "length": length,
        "success_rate": successes / episodes,
        "mean_subtasks_completed": float(np.mean(completed)),
        "segments": segments,
        "crash_points": {k: [list(p) for p in v] for k, v in crash_points.items()},
        "value_on_entry": {
            fate: {"n": len(v), "mean": float(np.mean(v)) if v else None, "std": float(np.std(v)) if v else None}
            for fate, v in values.items()
        },
        "argmin_value_counts": {F110_SUBTASKS[i]: int(n) for i, n in enumerate(argmin_counts)},
    }


def plot_crashes(stats: dict[str, Any], path: Path) -> None:
    """Five panels: each segment's walls, its completion region, and the crash points by preceding segment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {None: "black"} | {i: f"C{i}" for i in range(len(F110_SUBTASKS))}
    fig, axes = plt.subplots(1, len(F110_SUBTASKS), figsize=(4 * len(F110_SUBTASKS), 4.6))
    for ax, name in zip(axes, F110_SUBTASKS):
        segment = SEGMENTS[F110_SUBTASKS.index(name)]
        for wall in segment.walls:
            ax.plot(wall[:, 0], wall[:, 1], color="0.3", lw=1.5)
        region = np.vstack([segment.completion_polygon, segment.completion_polygon[:1]])
        ax.fill(region[:, 0], region[:, 1], color="tab:green", alpha=0.25, lw=0)
        points = stats["crash_points"][name]
        for previous in [None, *range(len(F110_SUBTASKS))]:
            mine = [(x, y) for x, y, p in points if p == previous]
            if mine:
                xy = np.asarray(mine)
                label = "episode start" if previous is None else f"after {F110_SUBTASKS[previous]}"
                ax.scatter(xy[:, 0], xy[:, 1], s=12, color=colours[previous], label=label, zorder=3)
        seg = stats["segments"][name]
        ax.set_title(f"{name}: {seg['crash']} crashes / {seg['attempts']} attempts")
        ax.set_aspect("equal")
        ax.set_xlim(segment.view_centre[0] - 5, segment.view_centre[0] + 5)
        ax.set_ylim(segment.view_centre[1] - 6, segment.view_centre[1] + 4)
        if points:
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Crash points in each segment's frame (colour: preceding segment)")
    fig.tight_layout()
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=110)
    plt.close(fig)


def _fmt(rate: float | None) -> str:
    return "-" if rate is None else f"{rate:.2f}"


def markdown(result: dict[str, Any]) -> str:
    """The report: per-segment table, pair matrix, and the values at the jumps."""
    long = result["long_tasks"]
    lines = [
        "# F1/10th options: crashes and completions per segment",
        "",
        f"Command: `{result['command']}`; model `{result['model']}` ({result['num_timesteps']:,} env steps); "
        f"deterministic actions; {result['machine']}; {result['wall_s']:.0f} s.",
        "",
        f"## Tasks of {long['length']} segments against the random adversary ({long['episodes']} episodes)",
        "",
        f"Success {long['success_rate']:.2f}, mean segments completed {long['mean_subtasks_completed']:.2f}.",
        "",
        "| segment | attempts | completed | crashed | timed out | completion rate |",
        "|---|---|---|---|---|---|",
    ]
    for name, s in long["segments"].items():
        counts = f"{s['attempts']} | {s['complete']} | {s['crash']} | {s['timeout']}"
        lines.append(f"| {name} | {counts} | {_fmt(s['completion_rate'])} |")
    lines += ["", "Value estimate V~(jump(s), s') of the next segment at each jump, by that segment's fate:", ""]
    lines += ["| fate of the next segment | n | mean V~ | std |", "|---|---|---|---|"]
    for fate, v in long["value_on_entry"].items():
        mean = "-" if v["mean"] is None else f"{v['mean']:.1f}"
        std = "-" if v["std"] is None else f"{v['std']:.1f}"
        lines.append(f"| {fate} | {v['n']} | {mean} | {std} |")
    counts = ", ".join(f"{k} {n}" for k, n in long["argmin_value_counts"].items())
    lines += ["", f"Segment of lowest value at the jumps (ROSAC's believed worst next segment): {counts}.", ""]
    pairs = result["pairs"]
    n = next(iter(pairs.values()))["episodes"]
    lines += [
        f"## After each preceding segment (tasks of two segments, {n} episodes per pair)",
        "",
        "Completion rate of the current segment among episodes that completed the preceding one "
        "(in brackets: how many did).",
        "",
        "| preceding \\ current | " + " | ".join(F110_SUBTASKS) + " |",
        "|---|" + "---|" * len(F110_SUBTASKS),
    ]
    for p in F110_SUBTASKS:
        cells = []
        for c in F110_SUBTASKS:
            cell = pairs[f"{p}->{c}"]
            cells.append(f"{_fmt(cell['completion_rate'])} ({cell['arrived']})")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the diagnosis and write ``<out>.{json,md,png}``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="a ROSAC .zip trained on RobustF110-v0")
    parser.add_argument("--episodes", type=int, default=200, help="random-adversary tasks")
    parser.add_argument("--length", type=int, default=25, help="segments per task")
    parser.add_argument("--pair-episodes", type=int, default=40, help="episodes per (preceding, current) pair")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(RESULTS / "f110_diagnosis"), help="output path without suffix")
    args = parser.parse_args(argv)
    for name in ("episodes", "length", "pair_episodes", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be a positive integer")
    th.set_num_threads(args.threads)
    start = time.perf_counter()
    model = ROSAC.load(args.model, device="cpu")
    env = gym.make(ENV_ID, max_episode_steps=-1)
    result: dict[str, Any] = {
        "command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *(argv if argv is not None else sys.argv[1:])]),
        "model": args.model,
        "num_timesteps": int(model.num_timesteps),
        "machine": f"{platform.machine()}, torch threads {args.threads}",
        "long_tasks": long_task_stats(model, env, args.episodes, args.length, args.seed),
        "pairs": pair_table(model, env, args.pair_episodes, args.seed + 10**6),
    }
    result["wall_s"] = time.perf_counter() - start
    out = Path(args.out)
    write_report(out, result, markdown(result))
    plot_crashes(result["long_tasks"], out.parent / f"{out.name}.png")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""ROSAC on RobustRooms-v0: training throughput against SB3's SAC, and robustness against SAC.

Throughput (``throughput``): env steps per second while training, ROSAC (3 subtask networks,
hidden 64, 100 rows per subtask) against SB3's ``SAC("MultiInputPolicy")`` (hidden 64, batch 300:
the same total batch), one gradient step per env step, both on one torch thread, measured in
interleaved repeats in one process (median). ROSAC is measured with and without relabelling.

Robustness (``robustness``): ROSAC and SAC trained with the paper's Rooms settings for
``--steps`` env steps on ``--seeds`` seeds, then evaluated against the exhaustive adversary (all
243 tasks of length 5, ``--episodes`` each: the worst task's success rate) and the random
adversary (100 episodes): success probability and mean subtasks completed.

    python benchmarks/bench_rosac.py throughput            # 3 repeats x 2,000 training steps
    python benchmarks/bench_rosac.py robustness --steps 300000 --seeds 0 1 2
    python benchmarks/bench_rosac.py throughput --quick
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import torch

import robust_options
from robust_options.algos import ROSAC
from robust_options.algos.rosac import PAPER_HYPERPARAMETERS
from robust_options.eval import evaluate

RESULTS = Path(__file__).resolve().parent / "results" / "rosac"
RUNS = Path(__file__).resolve().parent.parent / "runs" / "bench_rosac"
# The paper's Rooms settings, given to both methods alike (SB3's SAC would otherwise use its own).
ROOMS = PAPER_HYPERPARAMETERS["RobustRooms-v0"]
PAPER = dict(learning_rate=ROOMS["learning_rate"], ent_coef=ROOMS["ent_coef"], tau=0.005, gamma=0.99)


def make_rosac(seed: int, learning_starts: int, relabel: bool = True) -> ROSAC:
    return ROSAC(
        "MultiTaskPolicy",
        gym.make("RobustRooms-v0"),
        seed=seed,
        learning_starts=learning_starts,
        batch_size=100,
        relabel="auto" if relabel else False,
        policy_kwargs=dict(net_arch=[64, 64]),
        **PAPER,
    )


def make_sac(seed: int, learning_starts: int):
    from stable_baselines3 import SAC

    return SAC(
        "MultiInputPolicy",
        gym.make("RobustRooms-v0"),
        seed=seed,
        learning_starts=learning_starts,
        batch_size=300,
        policy_kwargs=dict(net_arch=[64, 64]),
        **PAPER,
    )


def throughput(steps: int, repeats: int, warmup: int) -> dict:
    models = {
        "ROSAC (relabel)": make_rosac(0, warmup),
        "ROSAC (no relabel)": make_rosac(0, warmup, relabel=False),
        "SAC MultiInputPolicy": make_sac(0, warmup),
    }
    for model in models.values():  # fill the buffer past learning_starts, and compile
        model.learn(warmup + 200)
    samples: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(repeats):  # interleaved: load drifts hit every model alike
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            samples[name].append(steps / (time.perf_counter() - start))
    medians = {name: statistics.median(values) for name, values in samples.items()}
    sac = medians["SAC MultiInputPolicy"]
    return {
        "benchmark": "training throughput on RobustRooms-v0 (env steps/s, one gradient step per env step)",
        "steps_per_repeat": steps,
        "repeats": repeats,
        "median_steps_per_second": {k: round(v, 1) for k, v in medians.items()},
        "ratio_vs_sac": {k: round(v / sac, 2) for k, v in medians.items()},
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
        "target": "ROSAC >= 1.0 x SAC",
        "target_met": medians["ROSAC (relabel)"] >= sac,
    }


def robustness(steps: int, seeds: list[int], episodes: int) -> dict:
    rows = []
    for seed in seeds:
        for name, factory in (("ROSAC", make_rosac), ("SAC", make_sac)):
            path = RUNS / f"{name.lower()}_s{seed}_{steps}.zip"
            if path.exists():
                model = (ROSAC if name == "ROSAC" else __import__("stable_baselines3").SAC).load(path)
                train_time = None
            else:
                model = factory(seed, 10_000)
                start = time.perf_counter()
                model.learn(steps)
                train_time = time.perf_counter() - start
                RUNS.mkdir(parents=True, exist_ok=True)
                model.save(path)
            worst = evaluate(
                model, "RobustRooms-v0", "exhaustive", length=5, n_episodes=episodes, seed=seed, progress_bar=False
            )
            rand = evaluate(model, "RobustRooms-v0", "random", length=5, n_episodes=100, seed=seed, progress_bar=False)
            row = {
                "method": name,
                "seed": seed,
                "steps": steps,
                "train_time_s": train_time,
                "worst_case_success": worst.worst_task_success_rate,
                "worst_task": list(worst.worst_task) if worst.worst_task is not None else None,
                "worst_task_subtasks": worst.mean_subtasks_completed,  # exhaustive: on the worst task
                "mean_success_over_tasks": worst.search["mean_task_success_rate"],
                "random_success": rand.success_rate,
                "random_mean_subtasks": rand.mean_subtasks_completed,
            }
            print(json.dumps(row))
            rows.append(row)
    summary = {}
    for name in ("ROSAC", "SAC"):
        mine = [r for r in rows if r["method"] == name]
        summary[name] = {
            key: {"mean": statistics.fmean(r[key] for r in mine), "per_seed": [round(r[key], 3) for r in mine]}
            for key in (
                "worst_case_success",
                "worst_task_subtasks",
                "mean_success_over_tasks",
                "random_success",
                "random_mean_subtasks",
            )
        }
    return {
        "benchmark": f"robustness on RobustRooms-v0 after {steps} env steps (exhaustive: 243 tasks x {episodes})",
        "seeds": seeds,
        "summary": summary,
        "runs": rows,
        "target": "ROSAC worst-case success >= 0.9, well above SAC",
    }


def write(name: str, result: dict, lines: list[str]) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    result["robust_options"] = robust_options.__version__
    result["command"] = "python benchmarks/bench_rosac.py " + " ".join(sys.argv[1:])
    lines = [*lines[:2], f"Command: `{result['command']}`.", "", *lines[2:]]
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=["throughput", "robustness"])
    parser.add_argument("--steps", type=int, default=None, help="training steps (per repeat / per run)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=20, help="episodes per task for the exhaustive adversary")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (same for every method)")
    parser.add_argument("--quick", action="store_true", help="smoke run")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.mode == "throughput":
        steps = args.steps or (300 if args.quick else 2_000)
        result = throughput(steps, 2 if args.quick else args.repeats, warmup=300 if args.quick else 1_000)
        lines = [
            "# ROSAC training throughput on RobustRooms-v0",
            "",
            f"{result['repeats']} interleaved repeats x {steps:,} training steps, median env steps/s, "
            f"torch threads = {args.threads}.",
            "",
            "| method | steps/s | vs SAC |",
            "|---|---|---|",
        ]
        lines += [f"| {k} | {v} | {result['ratio_vs_sac'][k]}x |" for k, v in result["median_steps_per_second"].items()]
        lines += ["", f"Target ROSAC >= 1.0 x SAC: {'met' if result['target_met'] else 'NOT met'}."]
        write("rosac_throughput" if not args.quick else "rosac_throughput_quick", result, lines)
    else:
        steps = args.steps or (3_000 if args.quick else 300_000)
        seeds = args.seeds[:1] if args.quick else args.seeds
        result = robustness(steps, seeds, 2 if args.quick else args.episodes)
        lines = [
            f"# ROSAC vs SAC robustness on RobustRooms-v0 ({steps:,} env steps, seeds {seeds})",
            "",
            f"Exhaustive adversary: all 243 tasks of 5 subtasks, {args.episodes} episodes each (same start "
            "states for every task). Random adversary: 100 episodes. Means over seeds, per seed in brackets.",
            "",
            "| method | worst-task success | subtasks on the worst task | mean success over all tasks "
            "| success vs random | subtasks vs random |",
            "|---|---|---|---|---|---|",
        ]
        for name, s in result["summary"].items():
            lines.append(
                f"| {name} | {s['worst_case_success']['mean']:.2f} {s['worst_case_success']['per_seed']} | "
                f"{s['worst_task_subtasks']['mean']:.2f} | {s['mean_success_over_tasks']['mean']:.2f} "
                f"{s['mean_success_over_tasks']['per_seed']} | {s['random_success']['mean']:.2f} "
                f"{s['random_success']['per_seed']} | {s['random_mean_subtasks']['mean']:.2f} |"
            )
        write("rosac_robustness" if not args.quick else "rosac_robustness_quick", result, lines)


if __name__ == "__main__":
    main()

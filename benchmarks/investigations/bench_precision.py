"""Does ROSAC learn as well with bfloat16 first layers as in float32? Learning curves, same seeds.

Trains ROSAC with ``precision="fp32"`` and ``precision="bf16"`` (everything else the env's
defaults) on the same seeds, evaluating every ``--eval-every`` env steps against the random
adversary (``--episodes`` episodes, tasks of the env's evaluation length), and writes
``benchmarks/investigations/results/precision/precision_<env>.{json,md}`` with the curves and wall-clock.

    python benchmarks/investigations/bench_precision.py rooms --steps 60000 --seeds 0 1
    python benchmarks/investigations/bench_precision.py f110 --steps 200000 --eval-every 50000 --seeds 0
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import robust_options
from robust_options._io import write_report
from robust_options.algos import ROSAC
from robust_options.eval import evaluate

RESULTS = Path(__file__).resolve().parent / "results" / "precision"
ENVS = {"rooms": ("RobustRooms-v0", 5), "f110": ("RobustF110-v0", 25)}


class Curve(BaseCallback):
    """Evaluate against the random adversary every ``every`` env steps."""

    def __init__(self, env_id: str, length: int, every: int, episodes: int, seed: int) -> None:
        super().__init__()
        self.env_id, self.length, self.every, self.episodes, self.seed = env_id, length, every, episodes, seed
        self.points: list[dict[str, float]] = []
        self.start = time.perf_counter()
        self.eval_time = 0.0

    def _on_step(self) -> bool:
        if self.model.num_timesteps % self.every == 0:
            start = time.perf_counter()
            result = evaluate(
                self.model,
                self.env_id,
                "random",
                length=self.length,
                n_episodes=self.episodes,
                seed=self.seed,
                progress_bar=False,
            )
            self.eval_time += time.perf_counter() - start
            point = {
                "steps": self.model.num_timesteps,
                "success": result.success_rate,
                "subtasks": result.mean_subtasks_completed,
                "train_seconds": round(time.perf_counter() - self.start - self.eval_time, 1),
            }
            self.points.append(point)
            print(json.dumps(point), flush=True)
        return True


def run(env_id: str, length: int, precision: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # bf16 emulated on CPUs without it: slow, still correct
        model = ROSAC("MultiTaskPolicy", env_id, seed=seed, precision=precision, learning_starts=args.learning_starts)
    curve = Curve(env_id, length, args.eval_every, args.episodes, seed)
    model.learn(args.steps, callback=curve)
    return {"precision": precision, "seed": seed, "curve": curve.points}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("env", choices=sorted(ENVS))
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument("--learning-starts", type=int, default=None, help="default: the env's (10,000)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tag", default="", help="suffix of the result files (runs split over processes)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    env_id, length = ENVS[args.env]
    runs = [run(env_id, length, p, seed, args) for seed in args.seeds for p in args.precisions]
    summary: dict[str, dict[str, float]] = {}
    for p in args.precisions:
        finals = [r["curve"][-1] for r in runs if r["precision"] == p and r["curve"]]
        if finals:
            summary[p] = {
                "final_success_mean": round(statistics.fmean(f["success"] for f in finals), 3),
                "final_subtasks_mean": round(statistics.fmean(f["subtasks"] for f in finals), 3),
                "train_seconds_mean": round(statistics.fmean(f["train_seconds"] for f in finals), 1),
            }
    result = {
        "benchmark": f"ROSAC on {env_id}: bf16 vs fp32 first layers, success vs random (tasks of {length})",
        "command": "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "runs": runs,
        "summary": summary,
        "robust_options": robust_options.__version__,
    }
    lines = [
        f"# ROSAC on {env_id}: bfloat16 vs float32 first layers",
        "",
        f"`{result['command']}`. Success against the random adversary on tasks of {length}, "
        f"{args.episodes} episodes per evaluation; same seeds for both precisions. Shared machine: "
        "train seconds are indicative only.",
        "",
        "| precision | seed | " + " | ".join(f"{pt['steps']:,}" for pt in runs[0]["curve"]) + " |",
        "|---|---|" + "---|" * len(runs[0]["curve"]),
    ]
    for r in runs:
        cells = " | ".join(f"{pt['success']:.2f} ({pt['subtasks']:.1f})" for pt in r["curve"])
        lines.append(f"| {r['precision']} | {r['seed']} | {cells} |")
    lines += ["", "Cells: success rate (mean subtasks completed).", ""]
    for p, s in summary.items():
        lines.append(
            f"- {p}: final success {s['final_success_mean']}, subtasks {s['final_subtasks_mean']}, "
            f"{s['train_seconds_mean']} s of training"
        )
    write_report(RESULTS / f"precision_{args.env}{args.tag}", result, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Env steps per second of RobustRooms-v0: raw env, through gymnasium.make, and a naive baseline.

The baseline is a plain per-step numpy implementation of the same move, reward and end-point
safety test (the style of the paper's reference code, which measured about 11,000 steps/s on this
machine class); it is measured in the same run, so the ratio is meaningful on a noisy machine.

    python benchmarks/bench_rooms.py            # 5 repeats of 50,000 steps each
    python benchmarks/bench_rooms.py --quick    # a smoke run
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import robust_options
from robust_options.envs.rooms import RoomsEnv

RESULTS = Path(__file__).resolve().parent / "results" / "rooms"


class NaiveRooms:
    """The same move and reward with per-step numpy arrays and end-point checks only (no segments)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.goals = np.array([[-5.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
        self.reset()

    def reset(self):
        self.position = np.array([self.rng.uniform(0, 1), -4.0])
        self.subtask = int(self.rng.integers(3))
        self.steps = 0
        return self.position / 6

    def _legal(self, p):
        if np.all(np.abs(p) <= 4):
            return True
        if np.any(np.abs(p) > 6):
            return False
        return bool((abs(p[0]) <= 1 and abs(p[1]) >= 4) or (abs(p[1]) <= 1 and abs(p[0]) >= 4))

    def step(self, action):
        action = np.clip(action, -1, 1) * np.array([1.0, np.pi / 2])
        new = self.position + action[0] * np.array([np.cos(action[1]), np.sin(action[1])])
        reward = -np.linalg.norm(self.goals[self.subtask] - new) / 10
        safe = self._legal(new)
        if not safe:
            reward -= 25
        self.position = new
        self.steps += 1
        done = (not safe) or self.steps >= 25
        return new / 6, reward, done


def time_loop(step, reset, actions) -> float:
    start = time.perf_counter()
    for action in actions:
        if step(action):
            reset()
    return len(actions) / (time.perf_counter() - start)


def measure(steps: int, repeats: int, seed: int) -> dict:
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(steps, 2)).astype(np.float32)
    raw = RoomsEnv()
    made = gym.make("RobustRooms-v0")
    naive = NaiveRooms(seed)

    def gym_stepper(env):
        def step(action):
            _, _, terminated, truncated, _ = env.step(action)
            return terminated or truncated

        return step

    raw.reset(seed=seed)
    made.reset(seed=seed)
    gym_stepper(raw)(actions[0])  # compile / warm up
    rows = {"raw": [], "gym.make": [], "naive baseline": []}
    for _ in range(repeats):  # interleaved, so drifts in machine load hit all three alike
        rows["raw"].append(time_loop(gym_stepper(raw), raw.reset, actions))
        rows["gym.make"].append(time_loop(gym_stepper(made), made.reset, actions))
        rows["naive baseline"].append(time_loop(lambda a: naive.step(a)[2], naive.reset, actions))
    return {name: statistics.median(values) for name, values in rows.items()} | {"samples": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=50_000, help="steps per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="smoke run: 5,000 steps x 2")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.repeats = 5_000, 2
    result = measure(args.steps, args.repeats, args.seed)
    target = 30_000
    summary = {
        "benchmark": "RobustRooms-v0 env steps per second (single env, random actions, one core)",
        "command": "python benchmarks/bench_rooms.py " + " ".join(sys.argv[1:]),
        "steps_per_repeat": args.steps,
        "repeats": args.repeats,
        "median_steps_per_second": {k: round(result[k]) for k in ("raw", "gym.make", "naive baseline")},
        "ratio_gym_make_vs_naive": round(result["gym.make"] / result["naive baseline"], 2),
        "target_gym_make": target,
        "target_met": result["gym.make"] >= target,
        "samples": {k: [round(v) for v in vs] for k, vs in result["samples"].items()},
        "python": platform.python_version(),
        "robust_options": robust_options.__version__,
    }
    stem = "rooms_quick" if args.quick else "rooms"  # a smoke run keeps the full run's results
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [
        "# RobustRooms-v0 step throughput",
        "",
        f"Command: `{summary['command']}`.",
        "",
        f"{args.repeats} repeats x {args.steps:,} random-action steps, median steps/s (one core).",
        "",
        "| env | steps/s |",
        "|---|---|",
        *(f"| {k} | {v:,} |" for k, v in summary["median_steps_per_second"].items()),
        "",
        f"gym.make vs naive baseline: {summary['ratio_gym_make_vs_naive']}x; "
        f"target {target:,} steps/s through gym.make: {'met' if summary['target_met'] else 'NOT met'}.",
    ]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

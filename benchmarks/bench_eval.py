"""Cost of robust evaluation on Rooms: exhaustive worst case, MCTS and random adversaries.

Measures wall time and env steps per second of :func:`robust_options.eval.evaluate` for

* the exhaustive adversary: all 3^5 = 243 tasks of length 5, 20 episodes each (target: < 60 s);
* the MCTS adversary: 1000 simulations (sequential UCT, and 16 simulations at a time), then the
  found task on 100 fresh episodes;
* the random adversary: 100 episodes (the paper's protocol).

The policy is a trained model (``--model DIR``, a run directory from ``robust-options train``), or
by default a scripted waypoint policy that completes every subtask of every task (so every episode
runs its full length, the most expensive case), whose every ``predict`` call also runs the forward
pass of an untrained SB3 SAC actor of the paper's Rooms size (64, 64) on the batch, so that each
call costs what a network policy's does. ``--policy scripted`` leaves the network out.

    python benchmarks/bench_eval.py                       # 3 repeats, medians reported
    python benchmarks/bench_eval.py --model runs/rooms_rosac_s0
    python benchmarks/bench_eval.py --quick               # a smoke run
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import robust_options
from robust_options._io import write_report
from robust_options.eval import evaluate

RESULTS = Path(__file__).resolve().parent / "results" / "eval"
ENV_ID = "RobustRooms-v0"


def _towards(x: float, y: float, target_x: float, target_y: float) -> tuple[float, float]:
    dx, dy = target_x - x, target_y - y
    speed = min(1.0, math.hypot(dx, dy))
    if dx < 0:  # headings span +-pi/2: move backwards to go west
        return -speed, math.atan2(-dy, -dx) / (math.pi / 2)
    return speed, math.atan2(dy, dx) / (math.pi / 2)


class ScriptedRoomsPolicy:
    """Leaves each room through the exit half that lands right of the next room's bar: never fails.

    Args:
        network: an SB3 policy run on every batch (its actions discarded) to add a network's cost.
    """

    def __init__(self, network=None) -> None:
        self.network = network

    @staticmethod
    def _act(x: float, y: float, subtask: int) -> tuple[float, float]:
        if y < -2.0:  # rise out of the bottom door, right of the bar
            return _towards(x, y, 0.5, -1.5)
        # Line up with the exit half that lands right of the next room's bar, then go straight out.
        if subtask == 0:
            return _towards(x, y, -5.5 if x <= -3.4 and abs(y - 0.5) < 1e-3 else -3.5, 0.5)
        if subtask == 1:
            return _towards(x, y, 5.5 if x >= 3.4 and abs(y + 0.5) < 1e-3 else 3.5, -0.5)
        return _towards(x, y, 0.5, 5.5 if y >= 3.4 and abs(x - 0.5) < 1e-3 else 3.5)

    def predict(self, observation, deterministic: bool = True):
        """SB3's signature, on a batch of Dict observations."""
        if self.network is not None:
            self.network.predict(observation, deterministic=deterministic)
        positions = np.asarray(observation["observation"], dtype=np.float64).reshape(-1, 2) * 6.0
        subtasks = np.asarray(observation["subtask"]).reshape(-1)
        return np.array([self._act(p[0], p[1], int(s)) for p, s in zip(positions, subtasks)]), None


def load_policy(args: argparse.Namespace):
    """The policy to evaluate and a description of it."""
    if args.model is not None:
        from robust_options.algos.registry import get_algorithm

        run = json.loads((args.model / "run.json").read_text())
        if run["env_id"] != ENV_ID:
            raise SystemExit(f"--model: this benchmark is for {ENV_ID}, the run was trained on {run['env_id']}")
        model = get_algorithm(run["algo"]).load(str(args.model / "model.zip"))
        return model, f"trained model: {args.model} ({run['algo']}, {run['steps']} steps)"
    if args.policy == "scripted":
        return ScriptedRoomsPolicy(), "scripted waypoint policy (never fails: every episode runs its full length)"
    from stable_baselines3 import SAC

    network = SAC("MultiInputPolicy", gym.make(ENV_ID), seed=0, policy_kwargs={"net_arch": [64, 64]})
    description = (
        "scripted waypoint policy (never fails: every episode runs its full length), plus an untrained "
        "SB3 SAC (64, 64) actor forward pass on every predict batch for a network's cost"
    )
    return ScriptedRoomsPolicy(network.policy), description


def run_case(policy, adversary: str, repeats: int, **kwargs) -> dict:
    """Evaluate ``repeats`` times; the median wall time and steps/s, and the last result's figures."""
    times, rates = [], []
    result = None
    for _ in range(repeats):
        started = time.perf_counter()
        result = evaluate(policy, ENV_ID, adversary, progress_bar=False, **kwargs)
        elapsed = time.perf_counter() - started
        times.append(elapsed)
        rates.append(result.env_steps / elapsed)
    return {
        "adversary": adversary,
        "settings": {k: v for k, v in kwargs.items()},
        "wall_time_s_median": statistics.median(times),
        "wall_time_s_all": times,
        "env_steps": result.env_steps,
        "episodes": result.episodes_run,
        "env_steps_per_s_median": statistics.median(rates),
        "success_rate": result.success_rate,
        "worst_task": None if result.worst_task is None else "-".join(result.worst_task),
    }


def main() -> None:
    """Run the benchmark; print the figures and write JSON and Markdown results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="a run directory from 'robust-options train'")
    parser.add_argument("--policy", choices=("scripted+network", "scripted"), default="scripted+network")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per task for exhaustive (20)")
    parser.add_argument("--simulations", type=int, default=1000, help="MCTS budget (1000)")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--quick", action="store_true", help="a smoke run: one repeat, small budgets")
    parser.add_argument("--out", type=Path, default=RESULTS / "eval")
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.episodes, args.simulations = 1, 2, 100
        if args.out == RESULTS / "eval":
            args.out = RESULTS / "eval_quick"  # keep the full run's results

    policy, description = load_policy(args)
    load_before = os.getloadavg()
    # Warm-up: numba compilation (cached) and torch's first calls.
    evaluate(policy, ENV_ID, "random", length=2, n_episodes=4, progress_bar=False)
    cases = [
        run_case(policy, "exhaustive", args.repeats, length=5, n_episodes=args.episodes, batch_size=args.batch_size),
        run_case(
            policy,
            "mcts",
            args.repeats,
            length=5,
            n_episodes=100,
            batch_size=args.batch_size,
            adversary_kwargs={"n_simulations": args.simulations, "n_parallel": 1},
        ),
        run_case(
            policy,
            "mcts",
            args.repeats,
            length=5,
            n_episodes=100,
            batch_size=args.batch_size,
            adversary_kwargs={"n_simulations": args.simulations, "n_parallel": 16},
        ),
        run_case(policy, "random", args.repeats, length=5, n_episodes=100, batch_size=args.batch_size),
    ]
    command = "python benchmarks/bench_eval.py " + " ".join(sys.argv[1:])
    report = {
        "benchmark": "bench_eval",
        "command": command,
        "policy": description,
        "quick": args.quick,
        "repeats": args.repeats,
        "target": "exhaustive Rooms evaluation (243 tasks x 20 episodes) under 60 s",
        "exhaustive_under_target": cases[0]["wall_time_s_median"] < 60.0 if not args.quick else None,
        "cases": cases,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "torch_threads_outside_evaluation": torch.get_num_threads(),
            "torch_threads_during_evaluation": 1,  # evaluate()'s default
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
        "robust_options": robust_options.__version__,
    }
    lines = [
        "# Evaluation cost on RobustRooms-v0",
        "",
        f"Command: `{command}`.",
        f"Policy: {description}.",
        f"Medians of {args.repeats} repeat(s); {os.cpu_count()} CPUs; load average before "
        f"{load_before[0]:.2f}, after {report['machine']['load_average_after'][0]:.2f}"
        + (" (quick smoke run)" if args.quick else "")
        + ".",
        "",
        "| adversary | settings | episodes | env steps | wall time (s) | env steps/s | success | worst task |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for case in cases:
        settings = dict(case["settings"])
        settings.update(settings.pop("adversary_kwargs", {}))
        settings.pop("batch_size", None)
        text = ", ".join(f"{k}={v}" for k, v in settings.items())
        lines.append(
            f"| {case['adversary']} | {text} | {case['episodes']} | {case['env_steps']} | "
            f"{case['wall_time_s_median']:.2f} | {case['env_steps_per_s_median']:,.0f} | "
            f"{case['success_rate']:.3f} | {case['worst_task'] or ''} |"
        )
    lines.append("")
    if report["exhaustive_under_target"] is not None:
        verdict = "meets" if report["exhaustive_under_target"] else "misses"
        lines.append(f"Exhaustive worst case: {cases[0]['wall_time_s_median']:.1f} s, {verdict} the 60 s target.")
    markdown = "\n".join(lines) + "\n"
    print(markdown)
    json_path, md_path = write_report(args.out, report, markdown)
    print(f"written {json_path} and {md_path}")


if __name__ == "__main__":
    main()

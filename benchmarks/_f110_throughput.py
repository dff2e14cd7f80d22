"""What the throughput benchmarks of the obstacle-mode F1/10th envs share (``bench_f110_blocked.py``,
``bench_f110_turn.py``, ``bench_f110_obstacle_testing.py``): raw env steps per second on one pinned core,
the env beside ``RobustF110Rooms-v0`` in the same interleaved runs, so that the two compare on a shared
machine.

Two workloads for the env, each the median of ``--repeats`` runs with resets inside the timed loop:
uniformly random actions (drawn up front from a seeded generator, so the figure times the env), and
the actions of a scripted controller that completes subtasks, recorded once and replayed open loop on
the same seeds (each completion scans the completion observation and one candidate per next subtask).
``RobustF110Rooms-v0`` runs the same random actions between the env's runs. numpy and torch run
single-threaded.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import robust_options
from robust_options._io import write_report
from robust_options.envs.f110 import F110RoomsEnv
from robust_options.envs.f110.obstacles import F110ObstacleEnv

EnvFactory = Callable[[int], F110ObstacleEnv]
Controller = Callable[[np.ndarray, int], np.ndarray]


def cpu_model() -> str:
    """The CPU's model name as ``lscpu`` prints it (``platform.processor()`` where lscpu is missing)."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or platform.machine()
    for line in text.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def random_run(env: F110ObstacleEnv, actions: np.ndarray, seed: int) -> dict[str, float]:
    """Steps/s of ``env`` with ``actions``, resetting after every episode end."""
    env.reset(seed=seed)
    episodes = completions = crashes = 0
    started = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        completions += info["subtask_completed"]
        crashes += info["crashed"]
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - started
    return {"steps_per_s": len(actions) / elapsed, "episodes": episodes, "completions": completions, "crashes": crashes}


def record_driving(
    env: F110ObstacleEnv, controller: Controller, episodes: int, seed: int
) -> list[tuple[int, np.ndarray]]:
    """The controller's actions (from the state and the subtask) over ``episodes`` episodes."""
    recorded = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        actions = []
        while True:
            assert env.state is not None
            actions.append(controller(env.state, int(observation["subtask"])))
            observation, _, terminated, truncated, _ = env.step(actions[-1])
            if terminated or truncated:
                break
        recorded.append((seed + episode, np.array(actions)))
    return recorded


def replay_run(env: F110ObstacleEnv, recorded: list[tuple[int, np.ndarray]]) -> dict[str, float]:
    """Steps/s replaying recorded episodes on their seeds (the same trajectories)."""
    steps = completions = crashes = 0
    started = time.perf_counter()
    for seed, actions in recorded:
        env.reset(seed=seed)
        for action in actions:
            info = env.step(action)[4]
            completions += info["subtask_completed"]
            crashes += info["crashed"]
        steps += len(actions)
    elapsed = time.perf_counter() - started
    return {"steps_per_s": steps / elapsed, "episodes": len(recorded), "completions": completions, "crashes": crashes}


def _median(runs: list[dict[str, float]]) -> dict[str, Any]:
    return {"median": statistics.median(r["steps_per_s"] for r in runs), "runs": runs}


def main(
    env_id: str, make_env: EnvFactory, controller: Controller, script: str, out: Path, argv: list[str] | None
) -> dict[str, Any]:
    """Run the benchmark of ``make_env(num_beams)`` and write its JSON and Markdown results under ``out``."""
    parser = argparse.ArgumentParser(description=f"Throughput of {env_id}: raw env steps per second on one core")
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per random run")
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure (the median is reported)")
    parser.add_argument("--num-beams", type=int, default=1081)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=out)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1 or args.num_beams < 1:
        parser.error("--steps, --repeats and --num-beams must be positive")
    torch.set_num_threads(1)
    core = None
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
    width = make_env(3).action_space.shape[0]
    actions = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.steps, 2)).astype(np.float32)
    random_run(make_env(args.num_beams), actions[:500, :width], args.seed)  # compile (or load) the kernels first
    random_run(F110RoomsEnv(num_beams=args.num_beams), actions[:500], args.seed)
    random, rooms = [], []
    for r in range(args.repeats):  # interleaved: both see the same load of a shared machine
        random.append(random_run(make_env(args.num_beams), actions[:, :width], args.seed + r))
        rooms.append(random_run(F110RoomsEnv(num_beams=args.num_beams), actions, args.seed + r))
    recorded = record_driving(make_env(args.num_beams), controller, max(1, args.steps // 500), args.seed)
    driving = [replay_run(make_env(args.num_beams), recorded) for _ in range(args.repeats)]
    command = f"OMP_NUM_THREADS=1 python {script} " + " ".join(sys.argv[1:] if argv is None else argv)
    result = {
        "benchmark": f"{env_id} raw env steps per second",
        "command": command.strip(),
        "robust_options_version": robust_options.__version__,
        "machine": {
            "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count(),
            "pinned_core": core,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        },
        "settings": {"steps": args.steps, "repeats": args.repeats, "num_beams": args.num_beams, "seed": args.seed},
        "random_actions": _median(random),
        "controller_replay": _median(driving),
        "f110_rooms_random_actions": _median(rooms),
    }
    mix_random, mix_driving = random[0], driving[0]
    lines = [
        f"# {env_id} throughput",
        "",
        f"`{result['command']}`",
        "",
        f"One raw env ({args.num_beams} beams), one pinned core of a {result['machine']['cpu_model']} "
        f"({os.cpu_count()} CPUs, shared with other jobs), median of {args.repeats} runs, resets included.",
        "",
        "| workload | steps/s (median) | per run |",
        "|---|---:|---|",
        f"| random actions | {result['random_actions']['median']:,.0f} | {args.steps:,} steps, "
        f"{mix_random['episodes']} episodes, {mix_random['completions']} completions, "
        f"{mix_random['crashes']} crashes |",
        f"| scripted controller, replayed | {result['controller_replay']['median']:,.0f} | "
        f"{sum(len(a) for _, a in recorded):,} steps, {mix_driving['completions']} completions, "
        f"{mix_driving['crashes']} crashes |",
        f"| `RobustF110Rooms-v0`, random actions (same runs) | {result['f110_rooms_random_actions']['median']:,.0f} | "
        f"{args.steps:,} steps |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    write_report(args.out, result, text)
    return result

"""Throughput of RobustF110Rooms-v0: raw env steps per second on one CPU core.

Two workloads, each the median of ``--repeats`` runs with resets inside the timed loop: uniformly
random actions (drawn up front from a seeded generator, so the figure times the env; the car mostly
crashes within a few steps), and the actions of a waypoint controller that completes every subtask,
recorded once and replayed open loop on the same seeds (a completion every ~30 steps, each scanning
the completion observation and one candidate per next subtask). ``RobustF110-v0`` with random
steering is timed in the same runs, interleaved, so that the two compare on a shared machine. The
process is pinned to one core and runs numpy and torch single-threaded.

    OMP_NUM_THREADS=1 python benchmarks/bench_f110_rooms.py

writes ``benchmarks/results/suite/f110_rooms/throughput.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import robust_options
from robust_options._io import write_report
from robust_options.envs.f110 import F110Env, F110RoomsEnv

RESULTS = Path(__file__).resolve().parent / "results" / "suite" / "f110_rooms"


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


def _waypoint_action(state: np.ndarray, subtask: int) -> np.ndarray:
    """Pure pursuit from the state: out of the bottom hall on the wider side of the bar, into the named hall."""
    x, y, _, heading, obstacle_x, obstacle_y, _ = (float(v) for v in state)
    bias = (0.2, -0.2, 0.0)[subtask]
    pass_x = obstacle_x + (-0.95 if obstacle_x > -bias else 0.95)
    if y < -2.9:
        target = (float(np.clip(pass_x, -0.4, 0.4)), -2.5)
    elif y < obstacle_y + 0.2:
        target = (pass_x, obstacle_y + 0.4)
    elif subtask == 0:
        target = (-2.8, 0.0) if x > -2.2 else (-7.5, 0.0)
    elif subtask == 1:
        target = (2.8, 0.0) if x < 2.2 else (7.5, 0.0)
    else:
        target = (0.0, 2.8) if y < 2.2 else (0.0, 7.5)
    error = (math.atan2(target[1] - y, target[0] - x) - heading + math.pi) % (2 * math.pi) - math.pi
    return np.array([0.4, np.clip(2.5 * error, -1.0, 1.0)], dtype=np.float32)


def random_run(num_beams: int, actions: np.ndarray, seed: int, env_class: type = F110RoomsEnv) -> dict[str, float]:
    """Steps/s of a fresh ``env_class`` with ``actions``, resetting after every episode end."""
    env = env_class(num_beams=num_beams)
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


def record_driving(num_beams: int, episodes: int, seed: int) -> list[tuple[int, np.ndarray]]:
    """The controller's actions over ``episodes`` episodes of 500 steps (random next subtasks)."""
    env = F110RoomsEnv(num_beams=num_beams)
    recorded = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        actions = []
        while True:
            assert env.state is not None
            actions.append(_waypoint_action(env.state, int(observation["subtask"])))
            observation, _, terminated, truncated, _ = env.step(actions[-1])
            if terminated or truncated:
                break
        recorded.append((seed + episode, np.array(actions)))
    return recorded


def replay_run(num_beams: int, recorded: list[tuple[int, np.ndarray]]) -> dict[str, float]:
    """Steps/s replaying recorded episodes on their seeds (the same trajectories)."""
    env = F110RoomsEnv(num_beams=num_beams)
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


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark and write its JSON and Markdown results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per random run")
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure (the median is reported)")
    parser.add_argument("--num-beams", type=int, default=1081)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "throughput")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1 or args.num_beams < 1:
        parser.error("--steps, --repeats and --num-beams must be positive")
    torch.set_num_threads(1)
    core = None
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
    actions = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.steps, 2)).astype(np.float32)
    steering = actions[:, 1:]
    random_run(args.num_beams, actions[:500], args.seed)  # compile (or load) the kernels outside the timing
    random_run(args.num_beams, steering[:500], args.seed, F110Env)
    random, track = [], []
    for r in range(args.repeats):  # interleaved: both see the same load of a shared machine
        random.append(random_run(args.num_beams, actions, args.seed + r))
        track.append(random_run(args.num_beams, steering, args.seed + r, F110Env))
    recorded = record_driving(args.num_beams, max(1, args.steps // 500), args.seed)
    driving = [replay_run(args.num_beams, recorded) for _ in range(args.repeats)]
    result = {
        "benchmark": "RobustF110Rooms-v0 raw env steps per second",
        "command": "OMP_NUM_THREADS=1 python benchmarks/bench_f110_rooms.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "robust_options_version": robust_options.__version__,
        "machine": {
            "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count(),
            "pinned_core": core,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        },
        "settings": {"steps": args.steps, "repeats": args.repeats, "num_beams": args.num_beams, "seed": args.seed},
        "random_actions": _median(random),
        "controller_replay": _median(driving),
        "f110_random_steering": _median(track),
    }
    mix_random, mix_driving = random[0], driving[0]
    lines = [
        "# RobustF110Rooms-v0 throughput",
        "",
        f"`{result['command']}`",
        "",
        f"One raw env (`F110RoomsEnv`, {args.num_beams} beams), one pinned core of a {result['machine']['cpu_model']} "
        f"({os.cpu_count()} CPUs, shared with other jobs), median of {args.repeats} runs, resets included.",
        "",
        "| workload | steps/s (median) | per run |",
        "|---|---:|---|",
        f"| random actions | {result['random_actions']['median']:,.0f} | {args.steps:,} steps, "
        f"{mix_random['episodes']} episodes, {mix_random['completions']} completions, "
        f"{mix_random['crashes']} crashes |",
        f"| waypoint controller, replayed | {result['controller_replay']['median']:,.0f} | "
        f"{sum(len(a) for _, a in recorded):,} steps, {mix_driving['completions']} completions, "
        f"{mix_driving['crashes']} crashes |",
        f"| `RobustF110-v0`, random steering (same runs) | {result['f110_random_steering']['median']:,.0f} | "
        f"{args.steps:,} steps |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    write_report(args.out, result, text)
    return result


if __name__ == "__main__":
    main()

"""Throughput of RobustAntRooms-v0: raw env steps per second, and ROSAC's training steps per second.

* ``env``: one raw env (``AntRoomsEnv``, no wrappers), uniformly random torques drawn up front from
  a seeded generator, resets inside the timed loop (random torques crash the ant, unhealthy, every
  ~60 steps); the median of ``--repeats`` runs.
* ``rosac``: ROSAC with the env's registered settings (the authors' ``test/ant_rooms/masac.py``:
  (256, 256) networks, 256 rows per subtask, lr 3e-4, entropy 0.1), ``--warmup`` random steps
  first (``learning_starts``), then ``--train-steps`` steps with one gradient step each, timed; one
  torch thread.

From these, the wall-clock a run of the authors' budgets needs on this machine: ``masac.py`` trains
1.5M steps; ``cegrl.py`` 5 iterations x 3 subtasks x 300,000 SAC steps (4.5M).

    OMP_NUM_THREADS=1 python benchmarks/bench_ant_rooms.py

writes ``benchmarks/results/suite/ant_rooms/throughput.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.algos import ROSAC
from robust_options.envs.ant_rooms import AntRoomsEnv

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _machine import machine  # noqa: E402

ENV_ID = "RobustAntRooms-v0"
RESULTS = HERE / "results" / "suite" / "ant_rooms" / "throughput"
# The authors' training budgets in env steps (keyshor/rosac, test/ant_rooms/masac.py and cegrl.py).
AUTHORS_BUDGETS = {"masac.py (ROSAC)": 1_500_000, "cegrl.py (AROSAC)": 5 * 3 * 300_000}


def cpu_model() -> str:
    """The CPU's model name as ``lscpu`` prints it (``unknown`` where lscpu is missing)."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    for line in text.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def env_run(steps: int, seed: int) -> dict[str, float]:
    """Steps/s of a raw env with seeded random torques, resetting after every episode end."""
    env = AntRoomsEnv()
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, 8)).astype(np.float32)
    env.reset(seed=seed)
    episodes = crashes = 0
    started = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        crashes += info["crashed"]
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - started
    return {"steps_per_s": steps / elapsed, "episodes": episodes, "crashes": crashes}


def rosac_run(warmup: int, train_steps: int, seed: int) -> dict[str, float]:
    """ROSAC's env steps/s while training (one gradient step per env step), after ``warmup`` random steps."""
    model = ROSAC("MultiTaskPolicy", gym.make(ENV_ID), seed=seed, learning_starts=warmup, verbose=0)
    started = time.perf_counter()
    model.learn(warmup)
    warm = time.perf_counter() - started
    started = time.perf_counter()
    model.learn(train_steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - started
    return {
        "steps_per_s": train_steps / elapsed,
        "warmup_steps_per_s": warmup / warm,
        "batch_size": model.batch_size,
        "net_arch": list(model.policy.net_arch) if hasattr(model.policy, "net_arch") else None,
    }


def _hours(steps: int, rate: float) -> float:
    return steps / rate / 3600.0


def report(result: dict[str, Any]) -> str:
    """The Markdown page of a result."""
    host, env, rosac = result["machine"], result["env"], result["rosac"]
    lines = [
        "# RobustAntRooms-v0 throughput",
        "",
        f"`{result['command']}`",
        "",
        f"One process, one torch thread, on {host['cpu']} ({host['cpus']} CPUs, shared with other jobs); "
        f"MuJoCo {result['mujoco']}, torch {host['torch']}.",
        "",
        "| workload | steps/s | per run |",
        "|---|---:|---|",
        f"| raw env, random torques (median of {len(env['runs'])}) | {env['median']:,.0f} | "
        f"{result['env_steps']:,} steps, {statistics.median(r['episodes'] for r in env['runs']):.0f} episodes |",
        f"| ROSAC training (batch {rosac['batch_size']} per subtask, {rosac['net_arch']}) | "
        f"{rosac['steps_per_s']:,.1f} | {result['train_steps']:,} steps after {result['warmup']:,} random ones |",
        f"| ROSAC's random warm-up (no gradient steps) | {rosac['warmup_steps_per_s']:,.0f} | |",
        "",
        "Wall-clock of the authors' budgets at this ROSAC rate, one core:",
        "",
        "| budget | env steps | hours |",
        "|---|---:|---:|",
    ]
    for name, steps in AUTHORS_BUDGETS.items():
        lines.append(f"| {name} | {steps:,} | {_hours(steps, rosac['steps_per_s']):,.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run both workloads, print the report and write it under ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-steps", type=int, default=20_000, help="env steps per raw run")
    parser.add_argument("--repeats", type=int, default=3, help="raw runs (the median is reported)")
    parser.add_argument("--warmup", type=int, default=1_000, help="ROSAC's random steps before training")
    parser.add_argument("--train-steps", type=int, default=3_000, help="ROSAC's timed training steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if min(args.env_steps, args.repeats, args.warmup, args.train_steps) < 1:
        parser.error("--env-steps, --repeats, --warmup and --train-steps must be positive")
    torch.set_num_threads(1)
    import mujoco

    runs = [env_run(args.env_steps, args.seed + i) for i in range(args.repeats)]
    result: dict[str, Any] = {
        "command": " ".join(
            ["OMP_NUM_THREADS=1 python benchmarks/bench_ant_rooms.py", *(sys.argv[1:] if argv is None else argv)]
        ),
        "machine": machine(cpu=cpu_model(), load_average_before=os.getloadavg()[0]),
        "mujoco": mujoco.__version__,
        "env_steps": args.env_steps,
        "warmup": args.warmup,
        "train_steps": args.train_steps,
        "env": {"median": statistics.median(r["steps_per_s"] for r in runs), "runs": runs},
        "rosac": rosac_run(args.warmup, args.train_steps, args.seed),
    }
    result["authors_budget_hours"] = {
        name: _hours(steps, result["rosac"]["steps_per_s"]) for name, steps in AUTHORS_BUDGETS.items()
    }
    text = report(result)
    print(text)
    write_report(args.out, result, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

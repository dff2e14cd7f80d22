"""Throughput of RobustPickPlace-v0 on one CPU core: raw env steps per second and ROSAC's training steps per second.

* env: random actions (episodes restart on a crash or a time limit), every reset included;
* ROSAC: ``ROSAC("MultiTaskPolicy", "RobustPickPlace-v0")`` with the registry's settings (the authors'
  SAC settings, ``(1024, 1024, 1024)`` networks, batch 256 per subtask, 21 subtasks) unless
  ``--net-arch`` / ``--batch-size`` say otherwise; ``--warmup`` random steps, then ``--train-steps``
  steps with a gradient step each, timed; ``torch.set_num_threads(1)``.

    OMP_NUM_THREADS=1 python benchmarks/bench_pick_place.py --warmup 1000 --train-steps 3000

writes ``benchmarks/results/suite/pick_place/throughput.{json,md}``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.algos import ROSAC
from robust_options.envs.pick_place import PickPlaceEnv

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _machine import machine  # noqa: E402

RESULTS = HERE / "results" / "suite" / "pick_place" / "throughput"


def env_steps_per_second(steps: int, seed: int = 0) -> dict[str, float]:
    """Random actions for ``steps`` steps, resets included."""
    env = PickPlaceEnv()
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    resets = 0
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            resets += 1
    elapsed = time.perf_counter() - start
    return {"steps": steps, "resets": resets, "seconds": elapsed, "steps_per_second": steps / elapsed}


def rosac_steps_per_second(warmup: int, train_steps: int, overrides: dict[str, Any]) -> dict[str, Any]:
    """ROSAC's steps per second once learning has started (one gradient step per env step)."""
    model = ROSAC("MultiTaskPolicy", "RobustPickPlace-v0", seed=0, learning_starts=warmup, **overrides)
    start = time.perf_counter()
    model.learn(warmup)
    warm = time.perf_counter() - start
    start = time.perf_counter()
    model.learn(train_steps, reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    return {
        "warmup_steps": warmup,
        "warmup_seconds": warm,
        "train_steps": train_steps,
        "train_seconds": elapsed,
        "steps_per_second": train_steps / elapsed,
        "net_arch": list(model.policy_kwargs.get("net_arch", [])) or overrides.get("policy_kwargs", {}).get("net_arch"),
        "batch_size": model.batch_size,
        "overrides": {key: value for key, value in overrides.items()},
    }


def main(argv: list[str] | None = None) -> None:
    """Measure and write the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-steps", type=int, default=3000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--net-arch", type=int, nargs="+", default=None, help="hidden sizes (default: the registry's)")
    parser.add_argument("--batch-size", type=int, default=None, help="per subtask (default: the registry's)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    for name in ("env_steps", "warmup", "train_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    th.set_num_threads(1)
    overrides: dict[str, Any] = {}
    if args.net_arch is not None:
        overrides["policy_kwargs"] = {"net_arch": args.net_arch}
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    env = env_steps_per_second(args.env_steps)
    rosac = rosac_steps_per_second(args.warmup, args.train_steps, overrides)
    command = "OMP_NUM_THREADS=1 python benchmarks/bench_pick_place.py " + " ".join(argv or sys.argv[1:])
    report = {"env": env, "rosac": rosac, "machine": machine(torch_threads=th.get_num_threads()), "command": command}
    info = report["machine"]
    text = "\n".join(
        [
            "# RobustPickPlace-v0 throughput (one CPU core)",
            "",
            f"    {command}",
            "",
            f"Machine: {info['processor']}, {info['cpus']} CPUs, torch {info['torch']}, 1 torch thread.",
            "",
            "| what | steps | seconds | steps/s |",
            "|---|---:|---:|---:|",
            f"| env, random actions (resets included) | {env['steps']} | {env['seconds']:.1f} | "
            f"{env['steps_per_second']:.0f} |",
            f"| ROSAC training (after {rosac['warmup_steps']} warm-up steps; net {rosac['net_arch']}, batch "
            f"{rosac['batch_size']} per subtask) | {rosac['train_steps']} | {rosac['train_seconds']:.1f} | "
            f"{rosac['steps_per_second']:.2f} |",
        ]
    )
    write_report(args.out, report, text)
    print(text)
    print(np.round(rosac["warmup_seconds"], 1), "s of warm-up")


if __name__ == "__main__":
    main()

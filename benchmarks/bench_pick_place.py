"""Throughput of RobustPickPlace-v0 on one CPU core: raw env steps per second and ROSAC's training steps per second.

* env: random actions (episodes restart on a crash or a time limit), every reset included;
* ROSAC, two settings, ``torch.set_num_threads(1)``, each ``--warmup`` random steps and then steps
  with a gradient step each, timed:

  - ``registry``: ``ROSAC("MultiTaskPolicy", "RobustPickPlace-v0")`` as registered (the authors' SAC
    settings: ``(1024, 1024, 1024)`` networks, batch 256 per subtask, 21 subtasks), for
    ``--registry-steps`` steps (a few: one step takes tens of seconds on one core);
  - ``small``: ``--net-arch`` and ``--batch-size`` (default ``(256, 256)``, 64 per subtask), for
    ``--train-steps`` steps.

    OMP_NUM_THREADS=1 python benchmarks/bench_pick_place.py --warmup 1000 --train-steps 3000 --registry-steps 3

writes ``benchmarks/results/suite/pick_place/throughput.{json,md}``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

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
        "net_arch": model.policy_kwargs.get("net_arch"),
        "batch_size": model.batch_size,
        "overrides": overrides,
    }


def main(argv: list[str] | None = None) -> None:
    """Measure and write the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-steps", type=int, default=3000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--registry-steps", type=int, default=3)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256], help="the small setting's hidden sizes")
    parser.add_argument("--batch-size", type=int, default=64, help="the small setting's batch per subtask")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    for name in ("env_steps", "warmup", "train_steps", "registry_steps", "batch_size"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    th.set_num_threads(1)
    env = env_steps_per_second(args.env_steps)
    small = {"policy_kwargs": {"net_arch": args.net_arch}, "batch_size": args.batch_size}
    rosac = {
        "registry": rosac_steps_per_second(args.warmup, args.registry_steps, {}),
        "small": rosac_steps_per_second(args.warmup, args.train_steps, small),
    }
    command = "OMP_NUM_THREADS=1 python benchmarks/bench_pick_place.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    report = {"env": env, "rosac": rosac, "machine": machine(torch_threads=th.get_num_threads()), "command": command}
    info = report["machine"]
    lines = [
        "# RobustPickPlace-v0 throughput (one CPU core)",
        "",
        f"    {command}",
        "",
        f"Machine: {info['processor']}, {info['cpus']} CPUs (shared with other runs), torch {info['torch']}, "
        "1 torch thread.",
        "",
        "| what | steps | seconds | steps/s |",
        "|---|---:|---:|---:|",
        f"| env, random actions (resets included) | {env['steps']} | {env['seconds']:.1f} | "
        f"{env['steps_per_second']:.0f} |",
    ]
    for name, result in rosac.items():
        lines.append(
            f"| ROSAC, {name} settings (net {result['net_arch']}, batch {result['batch_size']} per subtask; after "
            f"{result['warmup_steps']} warm-up steps) | {result['train_steps']} | {result['train_seconds']:.1f} | "
            f"{result['steps_per_second']:.3g} |"
        )
    text = "\n".join(lines)
    write_report(args.out, report, text)
    print(text)


if __name__ == "__main__":
    main()

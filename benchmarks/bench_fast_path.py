"""Training throughput on the fast path and on the plain path (``robust_options.algos.set_fast_path``).

The fast path (``src/robust_options/algos/common/_fast.py``, the default) holds the speed tricks
that use torch's and SB3's internals; the plain path does the same with public torch and SB3
calls (``tests/test_fast_path.py`` compares their numbers). Timed here, both paths in one process,
interleaved (fast, plain, fast, plain, ...), ``--repeats`` times, one torch thread:

* ``ROSAC``: the library's defaults for the env (``DEFAULT_HYPERPARAMETERS``; ``--precision``,
  default ``"auto"``: bf16 on F1/10th where the CPU has fast bf16) with ``learning_starts`` set to
  the warm-up. Two rates: **updates/s**, ``train()`` alone on the filled buffer (``--updates``
  gradient steps), and **env steps/s** of ``learn`` with one gradient step per env step (acting
  and env stepping included).
* ``SubtaskSAC``: AROSAC's per-subtask learner on subtask 0's MDP with the paper's per-subtask
  settings (``AROSAC_HYPERPARAMETERS``), env steps/s of ``learn`` (one gradient step each).

The table gives the medians and the fast-to-plain ratio of the medians, and the median of the
per-repeat ratios (the two paths' turns in a repeat are seconds apart, so they see about the same
load).

    python benchmarks/bench_fast_path.py                      # Rooms and F1/10th
    python benchmarks/bench_fast_path.py --envs f110 --precision fp32 --name history/fast_path_f110_fp32
    python benchmarks/bench_fast_path.py --quick              # smoke run

The machine may be shared: only the ratios measured in one run mean anything.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from _machine import machine

import robust_options
from robust_options._io import write_report
from robust_options.algos import ROSAC, fast_path_enabled, set_fast_path
from robust_options.algos.arosac.arosac import AROSAC_HYPERPARAMETERS
from robust_options.algos.arosac.subtask_training import SubtaskSAC
from robust_options.envs.wrappers import SubtaskMDP

RESULTS = Path(__file__).resolve().parent / "results" / "fast_path"
ENVS = {"f110": "RobustF110-v0", "rooms": "RobustRooms-v0"}
PATHS = {"fast": True, "plain": False}


def make_rosac(env_id: str, warmup: int, precision: str) -> ROSAC:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # bf16 warns where it is emulated
        return ROSAC("MultiTaskPolicy", gym.make(env_id), learning_starts=warmup, seed=0, precision=precision)


def make_subtask_sac(env_id: str, warmup: int) -> SubtaskSAC:
    paper = AROSAC_HYPERPARAMETERS[env_id]
    return SubtaskSAC(
        "MlpPolicy",
        SubtaskMDP(gym.make(env_id), 0, bonus="plain", start="naive"),
        learning_rate=paper["learning_rate"],
        ent_coef=paper["ent_coef"],
        batch_size=paper["batch_size"],
        policy_kwargs=dict(net_arch=paper["net_arch"]),
        learning_starts=warmup,
        seed=0,
        device="cpu",
    )


def timed(path: str, run: Callable[[], Any]) -> float:
    """Seconds ``run`` takes on ``path``."""
    set_fast_path(PATHS[path])
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def summary(samples: dict[str, list[float]]) -> dict[str, Any]:
    """Medians per path, the ratio of the medians and the median of the per-repeat ratios (fast / plain)."""
    medians = {path: statistics.median(values) for path, values in samples.items()}
    return {
        "median": {path: round(value, 1) for path, value in medians.items()},
        "ratio": round(medians["fast"] / medians["plain"], 3),
        "median_ratio_within_repeat": round(
            statistics.median(a / b for a, b in zip(samples["fast"], samples["plain"], strict=True)), 3
        ),
        "samples": {path: [round(value, 1) for value in values] for path, values in samples.items()},
    }


def rosac_throughput(
    env_id: str, steps: int, updates: int, repeats: int, warmup: int, precision: str
) -> dict[str, Any]:
    models = {path: make_rosac(env_id, warmup, precision) for path in PATHS}
    for path, model in models.items():  # past learning_starts, on each model's own path
        timed(path, lambda model=model: model.learn(warmup + 50))
    update_rates: dict[str, list[float]] = {path: [] for path in PATHS}
    step_rates: dict[str, list[float]] = {path: [] for path in PATHS}
    for _ in range(repeats):
        for path, model in models.items():
            seconds = timed(path, lambda model=model: model.train(updates, model.batch_size))
            update_rates[path].append(updates / seconds)
            seconds = timed(path, lambda model=model: model.learn(steps, reset_num_timesteps=False))
            step_rates[path].append(steps / seconds)
            print(
                f"  {env_id} ROSAC {path}: {update_rates[path][-1]:.1f} updates/s, {step_rates[path][-1]:.1f} steps/s"
            )
    return {
        "precision": models["fast"].policy.precision,
        "updates_per_repeat": updates,
        "steps_per_repeat": steps,
        "updates_per_second": summary(update_rates),
        "env_steps_per_second": summary(step_rates),
    }


def subtask_sac_throughput(env_id: str, steps: int, repeats: int, warmup: int) -> dict[str, Any]:
    models = {path: make_subtask_sac(env_id, warmup) for path in PATHS}
    for path, model in models.items():
        timed(path, lambda model=model: model.learn(warmup + 50))
    rates: dict[str, list[float]] = {path: [] for path in PATHS}
    for _ in range(repeats):
        for path, model in models.items():
            seconds = timed(path, lambda model=model: model.learn(steps, reset_num_timesteps=False))
            rates[path].append(steps / seconds)
            print(f"  {env_id} SubtaskSAC {path}: {rates[path][-1]:.1f} steps/s", flush=True)
    return {"steps_per_repeat": steps, "env_steps_per_second": summary(rates)}


def row(env: str, learner: str, rate: str, result: dict[str, Any]) -> str:
    median = result["median"]
    return (
        f"| {env} | {learner} | {rate} | {median['fast']} | {median['plain']} | {result['ratio']:.2f}x "
        f"| {result['median_ratio_within_repeat']:.2f}x |"
    )


def report(result: dict[str, Any]) -> str:
    lines = [
        "# Training throughput: the fast path against the plain path",
        "",
        f"`{result['command']}`: both paths in one process, interleaved, {result['repeats']} repeats, medians, "
        "one torch thread. CPU: "
        f"{result['machine']['cpu_model']}, {result['machine']['cpus']} cores, fast bf16: "
        f"{result['machine']['fast_bf16']}, torch {result['machine']['torch']}. {result['machine']['note']} "
        f"(load average {result['load_average']['start']} at the start, {result['load_average']['end']} at the end): "
        "read the ratios, not the absolute figures.",
        "",
        "| env | learner | rate | fast path | plain path | fast / plain (medians) | fast / plain (median per repeat) |",
        "|---|---|---|---|---|---|---|",
    ]
    for env in result["envs"].values():
        rosac = env["rosac"]
        lines += [
            row(env["env"], f"ROSAC ({rosac['precision']})", f"updates/s ({rosac['updates_per_repeat']})",
                rosac["updates_per_second"]),
            row(env["env"], f"ROSAC ({rosac['precision']})", f"env steps/s ({rosac['steps_per_repeat']})",
                rosac["env_steps_per_second"]),
            row(env["env"], "SubtaskSAC (fp32)", f"env steps/s ({env['subtask_sac']['steps_per_repeat']})",
                env["subtask_sac"]["env_steps_per_second"]),
        ]  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", choices=sorted(ENVS), default=["rooms", "f110"])
    parser.add_argument("--steps", type=int, default=None, help="env steps per repeat (F1/10th; Rooms x5)")
    parser.add_argument("--updates", type=int, default=None, help="ROSAC updates per repeat (F1/10th; Rooms x5)")
    parser.add_argument("--warmup", type=int, default=400, help="env steps before the timing (learning_starts)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"], help="ROSAC's")
    parser.add_argument("--quick", action="store_true", help="smoke run")
    parser.add_argument(
        "--name",
        default="fast_path",
        help="stem of the results files (results/fast_path/NAME.*; history/NAME for a variant)",
    )
    args = parser.parse_args()
    th.set_num_threads(1)
    steps = args.steps or (20 if args.quick else 50)
    updates = args.updates or (20 if args.quick else 50)
    repeats = 1 if args.quick else args.repeats
    warmup = 200 if args.quick else args.warmup
    before = fast_path_enabled()
    load_start = os.getloadavg()
    envs = {}
    for name in args.envs:
        scale = 1 if name == "f110" else 5
        env_id = ENVS[name]
        envs[name] = {
            "env": env_id,
            "rosac": rosac_throughput(env_id, scale * steps, scale * updates, repeats, warmup, args.precision),
            "subtask_sac": subtask_sac_throughput(env_id, scale * steps, repeats, warmup),
        }
    set_fast_path(before)
    result = {
        "benchmark": "training throughput on the fast path vs the plain path (set_fast_path)",
        "command": "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "machine": machine(
            torch_threads=1,
            note="The 2 cores were shared with two training runs while measured",
        ),
        "load_average": {
            "start": [round(value, 2) for value in load_start],
            "end": [round(value, 2) for value in os.getloadavg()],
        },
        "repeats": repeats,
        "robust_options": robust_options.__version__,
        "envs": envs,
    }
    stem = f"{args.name}_quick" if args.quick else args.name
    markdown = report(result)
    write_report(RESULTS / stem, result, markdown)
    print(markdown)


if __name__ == "__main__":
    main()

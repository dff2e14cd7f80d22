"""Training throughput of AROSAC's per-subtask learner: ``SubtaskSAC`` against SB3's ``SAC``.

AROSAC, DAGGER and NAIVE train one SAC per subtask on its subtask MDP
(``algos/arosac/subtask_training.py``). ``SubtaskSAC`` computes the same numbers as SB3's ``SAC``, bit for
bit (``tests/test_arosac.py``), with less work per update. Both train here on the subtask MDP of
subtask 0 (plain completion reward, the env's start states) with the paper's settings for the env
(``AROSAC_HYPERPARAMETERS``: F1/10th [128, 128], batch 128, lr 1e-3, entropy 0.06; Rooms [64, 64],
batch 100, lr 1e-2, entropy 0.05), one gradient step per env step, interleaved, ``--repeats``
times ``--steps`` env steps after a warm-up past ``learning_starts``, one torch thread. The script
checks that both end with identical weights. ``--bf16`` also times ``SubtaskSAC(precision="bf16")``
(its first layers multiply in bfloat16: other numbers, so outside the check); whether this CPU
multiplies bfloat16 natively is in the results (emulated, bf16 is slower than float32).

    python benchmarks/bench_subtask_sac.py                          # F1/10th and Rooms
    python benchmarks/bench_subtask_sac.py --envs f110 --steps 100 --repeats 7 --bf16

The machine may be shared: only the ratios measured in one run mean anything.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from _machine import machine
from stable_baselines3 import SAC

import robust_options
from robust_options._io import write_report
from robust_options.algos.arosac.arosac import AROSAC_HYPERPARAMETERS
from robust_options.algos.arosac.subtask_training import SubtaskSAC
from robust_options.envs.wrappers import SubtaskMDP

RESULTS = Path(__file__).resolve().parent / "results" / "subtask_sac"
ENVS = {"f110": "RobustF110-v0", "rooms": "RobustRooms-v0"}


def make(cls: type[SAC], env_id: str, warmup: int, **kwargs: Any) -> SAC:
    """``cls`` on subtask 0's MDP of ``env_id`` with the paper's per-subtask settings, seed 0."""
    paper = AROSAC_HYPERPARAMETERS[env_id]
    mdp = SubtaskMDP(gym.make(env_id), 0, bonus="plain", start="naive")
    return cls(
        "MlpPolicy",
        mdp,
        learning_rate=paper["learning_rate"],
        ent_coef=paper["ent_coef"],
        batch_size=paper["batch_size"],
        policy_kwargs=dict(net_arch=paper["net_arch"]),
        learning_starts=warmup,
        seed=0,
        device="cpu",
        **kwargs,
    )


def global_rng_state() -> tuple[Any, ...]:
    """The global random states SB3 draws from (Python, numpy: buffer sampling; torch: actions)."""
    return random.getstate(), np.random.get_state(), th.get_rng_state()  # noqa: NPY002


def set_global_rng_state(state: tuple[Any, ...]) -> None:
    """Restore a :func:`global_rng_state`."""
    random.setstate(state[0])
    np.random.set_state(state[1])  # noqa: NPY002
    th.set_rng_state(state[2])


def throughput(env_id: str, steps: int, repeats: int, warmup: int, bf16: bool = False) -> dict[str, Any]:
    """Median env steps/s of SB3's SAC, SubtaskSAC (and its bf16), interleaved; whether the first two agree.

    Each model keeps its own copy of the global random states between its turns, so the
    interleaved runs draw what two runs one after the other would, and can be compared bit for bit.
    """
    models, states = {}, {}
    configurations: list[tuple[str, type[SAC], dict[str, Any]]] = [("SB3 SAC", SAC, {}), ("SubtaskSAC", SubtaskSAC, {})]
    if bf16:
        configurations.append(("SubtaskSAC bf16", SubtaskSAC, {"precision": "bf16"}))
    for name, cls, kwargs in configurations:
        models[name] = make(cls, env_id, warmup, **kwargs)  # seeds the global generators
        states[name] = global_rng_state()
    samples: dict[str, list[float]] = {name: [] for name in models}
    for repeat in range(repeats + 1):  # the first: the warm-up past learning_starts, not timed
        for name, model in models.items():
            set_global_rng_state(states[name])
            start = time.perf_counter()
            model.learn(warmup + 50 if repeat == 0 else steps, reset_num_timesteps=False)
            elapsed = time.perf_counter() - start
            states[name] = global_rng_state()
            if repeat:
                samples[name].append(steps / elapsed)
                print(f"  {env_id} {name}: {samples[name][-1]:.1f} steps/s", flush=True)
    sb3, ours = models["SB3 SAC"], models["SubtaskSAC"]
    identical = all(th.equal(ours.policy.state_dict()[k], v) for k, v in sb3.policy.state_dict().items())
    medians = {name: statistics.median(v) for name, v in samples.items()}
    per_repeat = {
        name: statistics.median(a / b for a, b in zip(samples[name], samples["SB3 SAC"]))
        for name in models
        if name != "SB3 SAC"
    }
    return {
        "env": env_id,
        "steps_per_repeat": steps,
        "repeats": repeats,
        "median_steps_per_second": {k: round(v, 1) for k, v in medians.items()},
        "ratio": round(medians["SubtaskSAC"] / medians["SB3 SAC"], 3),
        "median_ratio_within_repeat": round(per_repeat["SubtaskSAC"], 3),
        "ratios_vs_sb3_sac": {name: round(medians[name] / medians["SB3 SAC"], 3) for name in per_repeat},
        "median_ratios_within_repeat": {name: round(value, 3) for name, value in per_repeat.items()},
        "identical_weights": identical,
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", choices=sorted(ENVS), default=["f110", "rooms"])
    parser.add_argument("--steps", type=int, default=100, help="env steps per repeat (F1/10th; Rooms x5)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=400, help="env steps before the timing (learning_starts)")
    parser.add_argument("--name", default="subtask_sac", help="stem of the results files (results/subtask_sac/NAME.*)")
    parser.add_argument("--bf16", action="store_true", help='also time SubtaskSAC(precision="bf16")')
    args = parser.parse_args()
    th.set_num_threads(1)
    command = "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
    runs = {
        name: throughput(ENVS[name], args.steps * (1 if name == "f110" else 5), args.repeats, args.warmup, args.bf16)
        for name in args.envs
    }
    if not all(run["identical_weights"] for run in runs.values()):
        sys.exit("SubtaskSAC and SB3's SAC ended with different weights")
    result = {
        "benchmark": "AROSAC's per-subtask learner: SubtaskSAC vs SB3 SAC, env steps/s, 1 gradient step per env step",
        "command": command,
        "machine": machine(),
        "torch": th.__version__,
        "robust_options": robust_options.__version__,
        "envs": runs,
    }
    lines = [
        "# AROSAC's per-subtask learner: SubtaskSAC vs SB3's SAC",
        "",
        f"`{command}`: subtask 0's MDP, the paper's per-subtask settings, {args.repeats} interleaved repeats, "
        "median env steps/s, one gradient step per env step, one torch thread. Both end with identical "
        "weights (checked). The machine may have been shared: read the ratios.",
        "",
        "| env | learner | steps/s | vs SB3 SAC (medians) | vs SB3 SAC (median per repeat) |",
        "|---|---|---|---|---|",
    ]
    for run in runs.values():
        for name, rate in run["median_steps_per_second"].items():
            ratio = run["ratios_vs_sb3_sac"].get(name, 1.0)
            within = run["median_ratios_within_repeat"].get(name)
            lines.append(
                f"| {run['env']} | {name} | {rate} | {ratio:.2f}x | {'' if within is None else f'{within:.2f}x'} |"
            )
    if args.bf16:
        native = "natively" if result["machine"]["fast_bf16"] else "emulated (no AVX512-BF16/AMX)"
        lines += ["", f"bf16 on this CPU: {native}."]
    paths = write_report(RESULTS / args.name, result, "\n".join(lines))
    print("\n".join(lines))
    print("wrote", *paths)


if __name__ == "__main__":
    main()

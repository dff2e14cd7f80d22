"""Where a ROSAC model's deterministic chain of options crashes, and what its critics say of it.

Acts deterministically (``predict(..., deterministic=True)``, as evaluation does) on one task from
``--episodes`` episode seeds; for each crash, prints its last states with the critics' min-Q of
the deterministic action and of ``--samples`` actions sampled from the online actor there. A
critic that values the crashing action as the sampled ones was never corrected on it.

    python benchmarks/investigations/probe_deterministic_crashes.py RUN/checkpoints/model_210000_steps.zip \\
        --task left-right-left-left-right --episodes 100 \\
        --out benchmarks/investigations/results/probe_deterministic_crashes/probe_crashes.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import atomic_write
from robust_options.algos import ROSAC


def min_q(model: ROSAC, observation: np.ndarray, subtask: int, actions: np.ndarray) -> np.ndarray:
    """The critics' min-Q of subtask ``subtask`` at ``observation`` for each of ``actions`` ``(N, A)``."""
    k, n = model.num_subtasks, len(actions)
    x = th.zeros(k, n, observation.shape[-1])
    x[subtask] = th.as_tensor(observation, dtype=th.float32)
    a = th.zeros(k, n, actions.shape[-1])
    a[subtask] = th.as_tensor(actions, dtype=th.float32)
    with th.no_grad():
        return model.critic(model.policy.features(x), a)[:, subtask].min(dim=0).values.numpy()


def _rounded(values: np.ndarray, digits: int) -> list[float]:
    return [round(float(value), digits) for value in np.ravel(values)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model")
    parser.add_argument("--env", default="RobustRooms-v0")
    parser.add_argument("--task", required=True, help="subtask names joined by '-'")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--last", type=int, default=3, help="states shown before each crash")
    parser.add_argument("--shown", type=int, default=3, help="crashes shown")
    parser.add_argument("--out", type=Path, default=None, help="also write the report (Markdown) here")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = ROSAC.load(args.model)
    model.policy.set_training_mode(False)
    task = args.task.split("-")
    env = gym.make(args.env, max_episode_steps=-1)
    lines = [f"`python {' '.join(sys.argv)}`", "", f"model `{args.model}`, task `{args.task}`", ""]
    crashes = 0
    for seed in range(args.episodes):
        obs, _ = env.reset(seed=seed, options={"task": task})
        trail = []
        while True:
            action, _ = model.predict(obs, deterministic=True)
            trail.append((np.array(obs["observation"]), int(obs["subtask"]), np.array(action)))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        if not info.get("crashed"):
            continue
        crashes += 1
        if crashes > args.shown:
            continue
        lines.append(f"episode seed {seed}: crash in `{model.subtask_names[trail[-1][1]]}` after {len(trail)} steps")
        lines.append("")
        lines.append(
            "| observation | deterministic action | its min-Q | sampled: mean min-Q | 10th pct | share below |"
        )
        lines.append("|---|---|---|---|---|---|")
        for observation, subtask, action in trail[-args.last :]:
            x = th.zeros(model.num_subtasks, args.samples, observation.shape[-1])
            x[subtask] = th.as_tensor(observation)
            th.manual_seed(seed)
            with th.no_grad():
                sampled = model.actor(model.policy.features(x), deterministic=False)[subtask].numpy()
            q_sampled = min_q(model, observation, subtask, sampled)
            q_det = float(min_q(model, observation, subtask, action[None])[0])
            lines.append(
                f"| {_rounded(observation, 3)} | {_rounded(action, 2)} | {q_det:.1f} | "
                f"{q_sampled.mean():.1f} | {np.percentile(q_sampled, 10):.1f} | {np.mean(q_sampled < q_det):.2f} |"
            )
        lines.append("")
    lines.append(f"crashes: {crashes} of {args.episodes} episodes")
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out is not None:
        with atomic_write(args.out) as handle:
            handle.write(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

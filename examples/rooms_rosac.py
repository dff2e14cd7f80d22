"""Train ROSAC and plain SAC on RobustRooms-v0, then compare them against the exhaustive adversary.

    python examples/rooms_rosac.py --steps 60000

ROSAC learns options that avoid the side-lane trap whatever the next room asks for; SAC with the
same budget typically does not, and the exhaustive adversary (all 243 five-subtask tasks) finds
the task on which it fails.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import torch
from stable_baselines3 import SAC

import robust_options  # noqa: F401  (registers the environments)
from robust_options.algos import ROSAC
from robust_options.eval import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)  # small networks: one thread is fastest

    rosac = ROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"), seed=args.seed)  # the paper's settings
    rosac.learn(args.steps, progress_bar=True)
    sac = SAC(
        "MultiInputPolicy",
        gym.make("RobustRooms-v0"),
        seed=args.seed,
        learning_rate=1e-2,
        ent_coef=0.05,
        batch_size=300,
        learning_starts=10_000,
        policy_kwargs=dict(net_arch=[64, 64]),
    )
    sac.learn(args.steps, progress_bar=True)

    for name, model in (("ROSAC", rosac), ("SAC", sac)):
        worst = evaluate(model, "RobustRooms-v0", "exhaustive", length=5, n_episodes=20, seed=0, progress_bar=False)
        print(
            f"{name}: worst task {list(worst.worst_task)} succeeds {worst.worst_task_success_rate:.0%}; "
            f"over all tasks {worst.success_rate:.0%}, {worst.mean_subtasks_completed:.2f} subtasks on average"
        )


if __name__ == "__main__":
    main()

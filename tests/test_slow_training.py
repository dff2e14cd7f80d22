"""Long training runs (``pytest -m slow``): ROSAC learns robust options on Rooms.

Deselected by default (pyproject's ``addopts``). The settings are those of
``benchmarks/bench_rosac.py --robustness`` (the paper's Rooms settings, Section 5), whose 300k-step
runs reached a worst-task success of 0.95-1.0 over all 243 tasks of 5 subtasks, where plain SAC
reached 0 (``benchmarks/results/rosac/rosac_robustness.md``). 60k steps suffice for seed 0: this test
passed with a worst-task success of 1.0 in 540 s on two shared CPU cores.
"""

from __future__ import annotations

import gymnasium as gym
import pytest

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos import ROSAC
from robust_options.eval import evaluate


@pytest.mark.slow
def test_rosac_learns_options_robust_to_every_task_of_five_subtasks_on_rooms():
    model = ROSAC(
        "MultiTaskPolicy",
        gym.make("RobustRooms-v0"),
        seed=0,
        learning_starts=10_000,
        batch_size=100,
        learning_rate=1e-2,
        ent_coef=0.05,
        tau=0.005,
        gamma=0.99,
        policy_kwargs=dict(net_arch=[64, 64]),
    )
    model.learn(60_000)
    worst = evaluate(model, "RobustRooms-v0", "exhaustive", length=5, n_episodes=20, seed=0, progress_bar=False)
    # The exhaustive adversary reports the worst of the 243 tasks.
    assert worst.success_rate >= 0.9

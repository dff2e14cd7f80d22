"""The rl-zoo3 integration's evaluations file: robust evaluations land in SB3's ``evaluations.npz`` layout.

rl-zoo3 itself is not needed here (its plots are driven in ``tests/test_rl_zoo3.py``): the file is
written by the integration's ``_record`` from a real SB3 ``EvalCallback`` and a real evaluation.
"""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from robust_options.algos import ROSAC
from robust_options.eval import evaluate
from robust_options.integrations import rl_zoo3 as zoo


def test_episode_outcomes_rebuild_every_episode_from_the_counts():
    model = ROSAC("MultiTaskPolicy", "RobustRooms-v0", seed=0, learning_starts=10, policy_kwargs=dict(net_arch=[8]))
    result = evaluate(model, "RobustRooms-v0", "random", length=3, n_episodes=12, seed=1, progress_bar=False)
    successes, completed = zoo.episode_outcomes(result)
    assert len(successes) == len(completed) == 12
    assert sum(successes) == result.successes
    assert np.mean(completed) == pytest.approx(result.mean_subtasks_completed)
    assert all(0 <= n <= 3 for n in completed)


def test_robust_evaluations_are_appended_to_evaluations_npz(tmp_path):
    env = make_vec_env("RobustRooms-v0", n_envs=1, seed=0)
    model = ROSAC("MultiTaskPolicy", env, seed=0, learning_starts=10, policy_kwargs=dict(net_arch=[8]))
    model.set_logger(configure(None, []))
    callback = EvalCallback(make_vec_env("RobustRooms-v0", n_envs=1), log_path=str(tmp_path), verbose=0)
    callback.init_callback(model)
    results = []
    for steps, seed in ((100, 1), (200, 2)):
        callback.num_timesteps = steps  # what the callback's on_step copies from the model
        result = evaluate(model, "RobustRooms-v0", "random", length=2, n_episodes=6, seed=seed, progress_bar=False)
        zoo._record(callback, result)
        results.append(result)
    log = np.load(tmp_path / "evaluations.npz")
    assert log["timesteps"].tolist() == [100, 200]
    assert log["results"].shape == (2, 6) and log["successes"].dtype == bool
    assert log["results"].mean(axis=1).tolist() == pytest.approx([r.success_rate for r in results])
    assert log["subtasks_completed"].mean(axis=1).tolist() == pytest.approx(
        [r.mean_subtasks_completed for r in results]
    )
    assert callback.last_mean_reward == results[-1].success_rate


def test_the_launcher_warns_when_a_run_would_never_update():
    pytest.importorskip("yaml")
    warning = zoo._learning_starts_warning("rosac", "RobustRooms-v0", 5000, [])
    assert warning is not None and "learning_starts=10000 >= --n-timesteps 5000" in warning
    assert "-params learning_starts:500" in warning
    assert zoo._learning_starts_warning("rosac", "RobustRooms-v0", 5000, ["learning_starts:100"]) is None
    assert zoo._learning_starts_warning("rosac", "RobustRooms-v0", 20_000, []) is None
    assert zoo._learning_starts_warning("rosac", "RobustRooms-v0", -1, []) is None  # the yaml's 350k
    assert zoo._learning_starts_warning("arosac", "RobustRooms-v0", 5000, []) is None  # no learning_starts

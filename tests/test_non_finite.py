"""NaN and inf (issue 33, item 7): refused where data enters a buffer, found after the update that
makes them, refused at load, and named by the env checker."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from robust_options.algos.registry import get_algorithm
from robust_options.algos.rosac import ROSAC
from robust_options.envs.env_checker import check_multitask_env

SMALL = dict(buffer_size=500, learning_starts=20, batch_size=8, policy_kwargs={"net_arch": [8]})


class BreaksAt(gym.Wrapper):
    """From env step ``at`` on, the reward (or the observation) is ``value``: a buggy wrapper."""

    def __init__(self, env: gym.Env, at: int, value: float, what: str = "reward") -> None:
        super().__init__(env)
        self.at, self.value, self.what, self.steps = at, value, what, 0

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps >= self.at:
            if self.what == "reward":
                reward = self.value
            else:
                observation = {**observation, "observation": np.full_like(observation["observation"], self.value)}
        return observation, reward, terminated, truncated, info


@pytest.mark.parametrize(
    ("relabel", "value", "what"),
    [(True, -np.inf, "reward"), (False, np.nan, "reward"), (False, np.nan, "observation"), ("auto", np.inf, "reward")],
)
def test_rosac_refuses_a_non_finite_step_where_it_enters_the_buffer(relabel, value, what):
    # Before: relabel=True passed -inf (its tolerance test held for an infinite reward) and trained
    # on; relabel=False trained NaN into every weight, seen a step later as "action must be finite".
    env = BreaksAt(gym.make("RobustRooms-v0"), at=30, value=value, what=what)
    model = ROSAC("MultiTaskPolicy", env, seed=0, relabel=relabel, **SMALL)
    name = "reward" if what == "reward" else r"next_obs\['observation'\]"
    with pytest.raises(ValueError, match=rf"{name}: the env gave a non-finite value \(-?(nan|inf)"):
        model.learn(60)
    assert model.num_timesteps == 30 and model.replay_buffer.size() == 29  # the steps before it were stored
    assert all(torch.isfinite(p).all() for p in model.policy.parameters())


def test_the_sac_baseline_refuses_a_nan_reward_too():
    env = BreaksAt(gym.make("RobustRooms-v0"), at=30, value=np.nan)
    model = get_algorithm("sac").make(env, seed=0, verbose=0, **SMALL)
    with pytest.raises(ValueError, match=r"reward: the env gave a non-finite value \(nan\)"):
        model.learn(60)


def test_a_diverged_update_stops_training_and_a_diverged_model_is_refused_at_load(tmp_path):
    model = ROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"), seed=0, **SMALL)
    model.learn(25)
    model.save(tmp_path / "fine.zip")
    with torch.no_grad():
        next(model.critic.parameters()).fill_(float("nan"))  # what a diverging update leaves
    with pytest.raises(FloatingPointError, match=r"non-finite training statistics \(.*critic_loss.*\) at update"):
        model.learn(5, reset_num_timesteps=False)
    model.save(tmp_path / "diverged.zip")
    with pytest.raises(ValueError, match=r"path: the model in .*diverged\.zip has non-finite weights \("):
        ROSAC.load(tmp_path / "diverged.zip")
    ROSAC.load(tmp_path / "fine.zip")


def test_the_checker_names_a_non_finite_observation():
    # Before: "same seed, different observations" (NaN != NaN in the determinism check).
    env = BreaksAt(gym.make("RobustRooms-v0"), at=5, value=np.nan, what="observation")
    with pytest.raises(AssertionError, match=r"the observation is not finite \(\[nan"):
        check_multitask_env(env, steps=100)

"""Observation transforms for ROSAC: the multi-task transform wrapper and the policy's running normalisation.

Both must give the step's observation, the candidates after a jump, the training adversary and
the relabelling functions one view of the states; checked against the raw env run in lockstep,
the contract checker, brute-force statistics and a save/load round trip.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from robust_options.algos import ROSAC
from robust_options.algos.rosac import PolicySnapshot
from robust_options.algos.rosac.policies import MultiTaskPolicy, ObservationNormalizer
from robust_options.envs import Adversary, RandomAdversary, TransformMultiTaskObservation, check_multitask_env
from rooms_controller import safe_action

METRES = 6.0  # Rooms' observations are positions / 6


def in_metres(env: gym.Env, inverse: bool = True) -> TransformMultiTaskObservation:
    """Rooms with positions in metres, shifted by 1 (an affine transform and its inverse)."""
    space = gym.spaces.Box(-8.0, 8.0, (2,), np.float32)
    return TransformMultiTaskObservation(
        env,
        lambda o: o * METRES + 1.0,
        space,
        inverse=(lambda o: (o - 1.0) / METRES) if inverse else None,
    )


def transformed_controller(observation: dict) -> np.ndarray:
    """The scripted Rooms controller, reading transformed observations."""
    return safe_action({**observation, "observation": (np.asarray(observation["observation"]) - 1.0) / METRES})


def metres(observation: np.ndarray) -> np.ndarray:
    return np.asarray(observation, dtype=np.float32) * METRES + np.float32(1.0)


def test_the_transform_wrapper_passes_the_multitask_checker_relabelling_included():
    env = in_metres(gym.make("RobustRooms-v0"))
    assert check_multitask_env(env, transformed_controller, steps=400) > 0


def test_every_observation_is_transformed_as_the_raw_env_run_in_lockstep_gives_it():
    raw, wrapped = gym.make("RobustRooms-v0"), in_metres(gym.make("RobustRooms-v0"))
    raw_obs, _ = raw.reset(seed=3)
    obs, _ = wrapped.reset(seed=3)
    completions = 0
    for _ in range(300):
        np.testing.assert_array_equal(obs["observation"], metres(raw_obs["observation"]))
        assert obs["subtask"] == raw_obs["subtask"]
        action = safe_action(raw_obs)
        raw_obs, raw_reward, raw_end, raw_cut, raw_info = raw.step(action)
        obs, reward, end, cut, info = wrapped.step(action)
        assert (reward, end, cut) == (raw_reward, raw_end, raw_cut)
        if raw_info["subtask_completed"]:
            completions += 1
            np.testing.assert_array_equal(info["candidate_observations"], metres(raw_info["candidate_observations"]))
            np.testing.assert_array_equal(info["completion_observation"], metres(raw_info["completion_observation"]))
        if end or cut:
            raw_obs, _ = raw.reset()
            obs, _ = wrapped.reset()
    assert completions >= 5
    np.testing.assert_array_equal(
        wrapped.current_observation()["observation"], metres(raw.unwrapped.current_observation()["observation"])
    )


class Recording(Adversary):
    """Records the candidates it is shown, and picks uniformly."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def choose(self, context) -> int:
        self.seen.append(np.array(context.candidate_observations))
        return RandomAdversary().choose(context)


def test_an_installed_adversary_sees_the_candidates_the_options_see():
    env = in_metres(gym.make("RobustRooms-v0"))
    adversary = Recording()
    env.set_adversary(adversary)
    obs, _ = env.reset(seed=0)
    shown = []
    for _ in range(300):
        obs, _, end, cut, info = env.step(transformed_controller(obs))
        if info["subtask_completed"] and info["next_subtask"] is not None:
            shown.append(info["candidate_observations"])
        if end or cut:
            obs, _ = env.reset()
    assert len(adversary.seen) == len(shown) >= 5
    for seen, candidates in zip(adversary.seen, shown):
        np.testing.assert_array_equal(seen, candidates)


def test_relabelling_functions_come_from_the_raw_ones_only_with_an_inverse():
    assert in_metres(gym.make("RobustRooms-v0"), inverse=False).subtask_functions is None
    env = in_metres(gym.make("RobustRooms-v0"))
    raw = env.unwrapped.subtask_functions
    functions = env.subtask_functions
    rng = np.random.default_rng(0)
    observation = rng.uniform(-1, 1, (8, 2)).astype(np.float32)
    following = rng.uniform(-1, 1, (8, 2)).astype(np.float32)
    action = rng.uniform(-1, 1, (8, 2)).astype(np.float32)
    crashed = np.zeros(8, dtype=bool)
    np.testing.assert_allclose(
        functions.reward(metres(observation), action, metres(following), crashed, 1),
        raw.reward(observation, action, following, crashed, 1),
        rtol=1e-5,
    )
    np.testing.assert_array_equal(functions.is_complete(metres(observation), 2), raw.is_complete(observation, 2))
    jumped = functions.jump(metres(observation), 0, 2)
    np.testing.assert_allclose(jumped, metres(raw.jump(observation, 0, 2)), rtol=1e-5)


def test_a_transform_of_the_wrong_shape_or_type_is_refused():
    env = gym.make("RobustRooms-v0")
    bad = TransformMultiTaskObservation(env, lambda o: o[..., :1], gym.spaces.Box(-8.0, 8.0, (2,), np.float32))
    with pytest.raises(ValueError, match="func must map"):
        bad.reset(seed=0)
    with pytest.raises(TypeError, match="func must be callable"):
        TransformMultiTaskObservation(env, 3, gym.spaces.Box(-1.0, 1.0, (2,)))
    with pytest.raises(TypeError, match="observation_space must be"):
        TransformMultiTaskObservation(env, np.negative, gym.spaces.Discrete(3))
    with pytest.raises(TypeError, match="multi-task contract"):
        TransformMultiTaskObservation(gym.make("Pendulum-v1"), np.negative, gym.spaces.Box(-1.0, 1.0, (3,)))


def test_rosac_trains_on_the_wrapped_env_relabelling_through_the_inverse():
    model = ROSAC("MultiTaskPolicy", in_metres(gym.make("RobustRooms-v0")), seed=0, learning_starts=100)
    assert model.subtask_functions is not None
    model.learn(300)
    assert model.replay_buffer.size() == 300
    assert np.abs(model.replay_buffer.observations[:300]).max() > 1.5  # the buffer holds metres
    no_inverse = ROSAC("MultiTaskPolicy", in_metres(gym.make("RobustRooms-v0"), inverse=False), seed=0)
    assert no_inverse.subtask_functions is None


def test_rosac_refuses_vecnormalize_naming_both_supported_routes():
    env = VecNormalize(DummyVecEnv([lambda: gym.make("RobustRooms-v0")]), norm_obs_keys=["observation"])
    with pytest.raises(ValueError, match=r"normalize_observations.*TransformMultiTaskObservation"):
        ROSAC("MultiTaskPolicy", env, seed=0)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 20), min_size=1, max_size=6), st.integers(0, 2**16))
def test_the_running_statistics_equal_sb3_s_running_mean_std(batch_sizes, seed):
    rng = np.random.default_rng(seed)
    normalizer, reference = ObservationNormalizer(3), RunningMeanStd(shape=(3,))
    for size in batch_sizes:
        batch = rng.normal(rng.uniform(-5, 5, 3), rng.uniform(0.1, 3, 3), (size, 3))
        normalizer.update(batch)
        reference.update(batch)
    np.testing.assert_allclose(normalizer.mean.numpy(), reference.mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(normalizer.var.numpy(), reference.var, rtol=1e-10, atol=1e-12)
    x = th.as_tensor(rng.normal(0, 20, (7, 3)), dtype=th.float32)
    expected = np.clip((x.numpy() - reference.mean) / np.sqrt(reference.var + 1e-8), -10, 10)
    np.testing.assert_allclose(normalizer(x).numpy(), expected, rtol=1e-5, atol=1e-5)


def test_rosac_normalises_every_observation_with_statistics_of_what_it_collected(tmp_path):
    env = gym.make("RobustRooms-v0")
    model = ROSAC("MultiTaskPolicy", env, seed=0, learning_starts=100, policy_kwargs={"normalize_observations": True})
    policy = model.policy
    normalizer = policy.observation_normalizer
    assert normalizer is policy.actor_target.observation_normalizer  # the averaged actor reads the same statistics
    model.learn(400)
    assert normalizer.count.item() == pytest.approx(400 + 1e-4)
    # the collected observations are in the buffer (the reset ones aside): their mean is close
    stored = model.replay_buffer.next_observations[:400].reshape(400, 2).astype(np.float64)
    np.testing.assert_allclose(normalizer.mean.numpy(), stored.mean(axis=0), atol=0.05)
    raw = th.tensor([[0.1, -0.3], [0.5, 0.9]])
    scaled = (raw.double() - normalizer.mean) / th.sqrt(normalizer.var + 1e-8)
    np.testing.assert_allclose(policy.features(raw).numpy(), scaled.clamp(-10, 10).numpy(), rtol=1e-5, atol=1e-6)
    # the adversary's subprocess copy and a reloaded model carry the statistics
    candidates = np.array([[0.2, 0.1], [-0.4, 0.3], [0.0, -0.9]], dtype=np.float32)
    snapshot = PolicySnapshot(policy, model.ent_coef_values())
    np.testing.assert_allclose(
        snapshot.candidate_values(candidates, th.Generator().manual_seed(1)),
        policy.candidate_values(candidates, model.ent_coef_values(), th.Generator().manual_seed(1)),
        rtol=1e-6,
    )
    model.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip")
    np.testing.assert_array_equal(loaded.policy.observation_normalizer.mean.numpy(), normalizer.mean.numpy())
    obs, _ = env.reset(seed=5)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_normalisation_is_refused_for_discrete_inner_observations():
    space = gym.spaces.Dict({"observation": gym.spaces.Discrete(5), "subtask": gym.spaces.Discrete(3)})
    with pytest.raises(ValueError, match="normalize_observations: only Box"):
        MultiTaskPolicy(space, gym.spaces.Box(-1.0, 1.0, (2,)), lambda _: 1e-3, normalize_observations=True)

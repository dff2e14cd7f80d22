"""The multi-task env contract (robust_options.envs.core), exercised on RobustRooms-v0."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import robust_options  # noqa: F401
from robust_options.envs import (
    Adversary,
    AdversaryContext,
    ExternalAdversary,
    FixedTaskAdversary,
    RandomAdversary,
    get_multitask_env,
    parse_task,
)
from robust_options.envs.env_checker import check_completion_info, check_determinism
from robust_options.envs.rooms import RoomsEnv
from rooms_controller import safe_action

LEFT, RIGHT, UP = 0, 1, 2


def play(env, policy=safe_action, max_steps=10_000):
    """Run one episode from the current state; return the list of (obs, reward, term, trunc, info)."""
    obs = env.unwrapped.current_observation()
    out = []
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


class AlwaysAdversary(Adversary):
    """Always picks one subtask; records what it saw."""

    def __init__(self, subtask: int) -> None:
        self.subtask = subtask
        self.contexts: list[AdversaryContext] = []

    def choose(self, context: AdversaryContext) -> int:
        self.contexts.append(context)
        return self.subtask


def test_structure_attributes():
    env = RoomsEnv(initial_subtask="right")
    assert env.subtasks == ("left", "right", "up") and env.num_subtasks == 3
    assert env.initial_subtask == RIGHT
    assert env.successors.shape == (3, 3) and env.successors.all()
    assert env.completion_bonus == 25.0 and env.gamma == 0.99
    assert env.subtask_time_limit == 25 and env.max_episode_steps == 150
    assert isinstance(env.adversary, RandomAdversary)
    assert get_multitask_env(gym.make("RobustRooms-v0")).subtasks == env.subtasks
    with pytest.raises(TypeError, match="multi-task contract"):
        get_multitask_env(gym.make("Pendulum-v1"))


def test_initial_subtask_is_uniform_when_unset_and_fixed_when_set():
    env = RoomsEnv()
    seen = [int(env.reset(seed=s)[0]["subtask"]) for s in range(300)]
    counts = np.bincount(seen, minlength=3)
    assert counts.min() > 70
    fixed = RoomsEnv(initial_subtask="up")
    assert {int(fixed.reset(seed=s)[0]["subtask"]) for s in range(20)} == {UP}
    assert int(env.reset(options={"initial_subtask": "left"})[0]["subtask"]) == LEFT


def test_completion_info_keys_and_shapes():
    # The contract's generic rules (keys, shapes, mask, candidates, the jump), on many completions...
    assert check_completion_info(RoomsEnv(), safe_action, steps=300) > 20
    # ...and one completion worked out by hand.
    adversary = AlwaysAdversary(LEFT)
    env = RoomsEnv(adversary=adversary)
    env.reset(seed=0, options={"initial_state": (0.5, -4.0), "initial_subtask": "up"})
    steps = play(env, max_steps=12)
    done = [s for s in steps if s[4]["subtask_completed"]]
    assert len(done) >= 1
    obs, reward, terminated, truncated, info = done[0]
    assert not terminated and not truncated
    assert info["completed_subtask"] == UP and info["next_subtask"] == LEFT
    assert info["allowed_next_subtasks"].dtype == bool and info["allowed_next_subtasks"].shape == (3,)
    candidates = info["candidate_observations"]
    assert candidates.shape == (3, 2) and candidates.dtype == np.float32
    np.testing.assert_array_equal(candidates[LEFT], obs["observation"])
    assert int(obs["subtask"]) == LEFT
    assert info["completion_observation"].shape == (2,)
    assert info["subtasks_completed"] == 1
    # Non-completing steps carry the flags and the count only.
    first = steps[0][4]
    assert first == {"subtask_completed": False, "crashed": False, "subtasks_completed": 0}
    # The adversary saw the completion.
    context = adversary.contexts[0]
    assert context.completed_subtask == UP and context.history == (UP,)
    np.testing.assert_array_equal(context.candidate_observations, candidates)


def test_subtask_completion_count_grows():
    env = RoomsEnv(max_episode_steps=None)
    env.reset(seed=0, options={"task": ["up", "left", "right", "up"]})
    counts = [s[4]["subtasks_completed"] for s in play(env)]
    assert counts == sorted(counts) and counts[-1] == 4
    assert env.history == [UP, LEFT, RIGHT, UP]


def test_subtask_time_limit_truncates():
    env = RoomsEnv()
    env.reset(seed=0, options={"initial_subtask": "up"})
    steps = play(env, policy=lambda obs: np.zeros(2, np.float32))
    assert len(steps) == 25
    assert steps[-1][3] and not steps[-1][2]
    assert not any(s[3] for s in steps[:-1])


def test_episode_cap_truncates_across_subtasks():
    env = RoomsEnv(max_episode_steps=30)
    env.reset(seed=0, options={"initial_state": (0.5, -4.0), "initial_subtask": "up"})
    steps = play(env)
    assert len(steps) == 30 and steps[-1][3] and not steps[-1][2]
    assert steps[-1][4]["subtasks_completed"] >= 2  # the cap, not the subtask limit, ended it


def test_time_limit_restarts_at_each_subtask():
    env = RoomsEnv(max_episode_steps=None)
    env.reset(seed=0, options={"task": ["up"] * 6})
    steps = play(env)
    assert len(steps) > 25 and steps[-1][4]["is_success"]


def test_fixed_task_completes_with_success():
    env = gym.make("RobustRooms-v0", max_episode_steps=None)
    env.reset(seed=3, options={"task": ["left", "right", "up", "right", "left"]})
    steps = play(env)
    obs, reward, terminated, truncated, info = steps[-1]
    assert terminated and not truncated and info["is_success"] is True
    assert info["next_subtask"] is None and info["subtasks_completed"] == 5
    assert int(obs["subtask"]) == LEFT  # the last subtask; no jump happened
    np.testing.assert_array_equal(obs["observation"], info["completion_observation"])
    next_subtasks = [s[4]["next_subtask"] for s in steps if s[4]["subtask_completed"]]
    assert next_subtasks == [RIGHT, UP, RIGHT, LEFT, None]


def test_max_subtasks_ends_with_success_under_the_installed_adversary():
    env = RoomsEnv(max_episode_steps=None, adversary=AlwaysAdversary(RIGHT))
    env.reset(seed=0, options={"max_subtasks": 3, "initial_subtask": "up"})
    steps = play(env)
    assert steps[-1][2] and steps[-1][4]["is_success"]
    assert env.history == [UP, RIGHT, RIGHT]


def test_failure_within_a_task_reports_no_success():
    env = RoomsEnv()
    env.reset(seed=0, options={"task": ["up", "up"], "initial_state": (3.5, 2.5)})
    _, _, terminated, _, info = env.step([1.0, 0.0])  # into the right wall
    assert terminated and info["is_success"] is False
    env.reset(seed=0, options={"task": ["up", "up"]})
    steps = play(env, policy=lambda obs: np.zeros(2, np.float32))
    assert steps[-1][3] and steps[-1][4]["is_success"] is False


def test_installed_adversary_is_used_and_a_task_overrides_it_for_one_episode():
    adversary = AlwaysAdversary(RIGHT)
    env = RoomsEnv(max_episode_steps=60)
    env.set_adversary(adversary)
    assert env.adversary is adversary
    env.reset(seed=0, options={"initial_subtask": "up"})
    chosen = [s[4]["next_subtask"] for s in play(env) if s[4]["subtask_completed"]]
    assert chosen and set(chosen) == {RIGHT}
    env.reset(seed=0, options={"task": ["up", "left", "up"]})
    chosen = [s[4]["next_subtask"] for s in play(env) if s[4]["subtask_completed"]]
    assert chosen == [LEFT, UP, None]
    env.reset(seed=0, options={"initial_subtask": "up"})  # back to the installed one
    chosen = [s[4]["next_subtask"] for s in play(env) if s[4]["subtask_completed"]]
    assert set(chosen) == {RIGHT}
    env.set_adversary(None)
    assert isinstance(env.adversary, RandomAdversary)


def test_adversary_installation_through_vec_env_method():
    vec = DummyVecEnv([lambda: RoomsEnv(initial_subtask="up") for _ in range(2)])
    vec.env_method("set_adversary", AlwaysAdversary(LEFT))
    assert all(isinstance(a, AlwaysAdversary) for a in vec.get_attr("adversary"))


def test_illegal_adversary_choices_raise():
    successors = np.array([[True, False, True], [True, True, True], [False, True, True]])
    env = RoomsEnv(successors=successors, adversary=AlwaysAdversary(LEFT))
    env.reset(seed=0, options={"initial_state": (0.5, 4.5), "initial_subtask": "up"})
    with pytest.raises(ValueError, match="may not follow 'up'"):
        env.step([1.0, 1.0])

    class Broken(Adversary):
        def choose(self, context):
            return "left"

    env = RoomsEnv(adversary=Broken())
    env.reset(seed=0, options={"initial_state": (0.5, 4.5), "initial_subtask": "up"})
    with pytest.raises(TypeError, match="integer subtask index"):
        env.step([1.0, 1.0])
    with pytest.raises(TypeError, match="choose"):
        RoomsEnv(adversary=object())


def test_successor_constraints_shape_the_mask_and_the_random_adversary():
    successors = np.array([[True, False, True], [True, True, True], [True, False, False]])
    env = RoomsEnv(successors=successors, max_episode_steps=None)
    for seed in range(10):
        env.reset(seed=seed, options={"initial_subtask": "up", "max_subtasks": 4})
        for _, _, _, _, info in play(env):
            if info["subtask_completed"]:
                np.testing.assert_array_equal(info["allowed_next_subtasks"], successors[info["completed_subtask"]])
                if info["next_subtask"] is not None:
                    assert successors[info["completed_subtask"], info["next_subtask"]]
    with pytest.raises(ValueError, match="may not follow"):
        env.reset(options={"task": ["up", "right"]})
    assert parse_task(["up", "left"], env.subtasks, successors) == (UP, LEFT)


def test_random_adversary_is_uniform_over_allowed():
    adversary = RandomAdversary()
    rng = np.random.default_rng(0)
    allowed = np.array([True, False, True])
    context = AdversaryContext(0, allowed, np.zeros((3, 2), np.float32), (0,), rng)
    counts = np.bincount([adversary.choose(context) for _ in range(3000)], minlength=3)
    assert counts[1] == 0 and abs(counts[0] - counts[2]) < 200


def test_fixed_task_adversary_follows_the_task_and_refuses_past_its_end():
    adversary = FixedTaskAdversary([2, 0, 1])
    ctx = lambda history: AdversaryContext(history[-1], np.ones(3, bool), np.zeros((3, 2)), history, None)  # noqa: E731
    assert adversary.choose(ctx((2,))) == 0 and adversary.choose(ctx((2, 0))) == 1
    with pytest.raises(ValueError, match="only 3 subtasks"):
        adversary.choose(ctx((2, 0, 1)))


def test_external_adversary_defers_the_jump():
    env = RoomsEnv(adversary=ExternalAdversary())
    env.reset(seed=0, options={"initial_state": (0.5, 4.5), "initial_subtask": "up"})
    obs, reward, terminated, truncated, info = env.step([1.0, 1.0])
    assert info["subtask_completed"] and info["awaiting_adversary"] and info["next_subtask"] is None
    assert env.awaiting_adversary and int(obs["subtask"]) == UP
    np.testing.assert_allclose(env.state, (0.5, 5.5))
    with pytest.raises(RuntimeError, match="choose_next_subtask"):
        env.step([0.0, 0.0])
    obs, info = env.choose_next_subtask("right")
    assert int(obs["subtask"]) == RIGHT and info["next_subtask"] == RIGHT
    np.testing.assert_allclose(env.state, (0.5, -4.5))
    np.testing.assert_allclose(obs["observation"], np.array([0.5, -4.5]) / 6, rtol=1e-6)
    assert env.history == [UP, RIGHT] and env.steps_in_subtask == 0
    with pytest.raises(RuntimeError, match="only valid right after"):
        env.choose_next_subtask(0)


def same_observation(a, b):
    return int(a["subtask"]) == int(b["subtask"]) and np.array_equal(a["observation"], b["observation"])


def test_current_observation_is_what_the_last_reset_step_or_jump_returned():
    env = RoomsEnv(adversary=ExternalAdversary())
    with pytest.raises(RuntimeError, match="call reset"):
        env.current_observation()
    obs, _ = env.reset(seed=0, options={"initial_state": (0.5, 3.5), "initial_subtask": "up"})
    assert same_observation(env.current_observation(), obs)
    obs, *_ = env.step([1.0, 1.0])
    assert same_observation(env.current_observation(), obs)
    obs, _, _, _, info = env.step([1.0, 1.0])
    assert info["awaiting_adversary"]  # the completion observation, in the completed subtask
    assert same_observation(env.current_observation(), obs) and int(obs["subtask"]) == UP
    obs, _ = env.choose_next_subtask("left")
    assert same_observation(env.current_observation(), obs) and int(obs["subtask"]) == LEFT


def test_naive_start_is_an_optional_hook_of_the_contract():
    from robust_options.envs import MultiTaskEnv
    from robust_options.envs.finite import GridRoomsEnv
    from robust_options.envs.wrappers import SubtaskMDP

    rooms = RoomsEnv()
    assert rooms.supports_naive_start
    rooms.reset(seed=3)
    first = rooms.sample_naive_initial_state(LEFT)
    rooms.reset(seed=3)
    np.testing.assert_array_equal(rooms.sample_naive_initial_state(LEFT), first)  # from the env's np_random

    class WithoutNaive(RoomsEnv):
        sample_naive_initial_state = MultiTaskEnv.sample_naive_initial_state

    for env in (WithoutNaive(), GridRoomsEnv()):
        assert not env.supports_naive_start
        with pytest.raises(NotImplementedError, match="offers no NAIVE start distribution"):
            env.sample_naive_initial_state(0)
        with pytest.raises(ValueError, match="does not override sample_naive_initial_state"):
            SubtaskMDP(env, 0, start="naive")


def test_seeding_is_deterministic():
    check_determinism(gym.make("RobustRooms-v0"), seed=7, steps=400)  # same seed, same trajectory

    def trajectory(seed):
        env = gym.make("RobustRooms-v0")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs["observation"].copy()]
        for _ in range(400):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            out.append((obs["observation"].copy(), int(obs["subtask"]), reward))
            if terminated or truncated:
                obs, _ = env.reset()
        return out

    a, c = trajectory(7), trajectory(8)  # another seed, another trajectory
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a[1:], c[1:]))


def test_random_adversary_is_seeded_by_the_env():
    def choices(seed):
        env = RoomsEnv(max_episode_steps=None)
        env.reset(seed=seed, options={"initial_subtask": "up", "max_subtasks": 12})
        return [s[4]["next_subtask"] for s in play(env) if s[4]["subtask_completed"]]

    assert choices(1) == choices(1)
    assert choices(1) != choices(2)


def test_envs_register_inside_subprocess_workers():
    vec = SubprocVecEnv([lambda: gym.make("robust_options:RobustRooms-v0") for _ in range(2)], start_method="spawn")
    try:
        obs = vec.reset()
        assert obs["observation"].shape == (2, 2)
        assert vec.get_attr("subtasks") == [("left", "right", "up")] * 2
    finally:
        vec.close()


def test_sb3_sac_learns_a_few_thousand_steps():
    from stable_baselines3 import SAC

    env = gym.make("RobustRooms-v0")
    model = SAC(
        "MultiInputPolicy", env, learning_starts=500, batch_size=64, seed=0, policy_kwargs=dict(net_arch=[32, 32])
    )
    model.learn(2_000)
    assert model.num_timesteps == 2_000
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)


def test_step_after_the_end_warns():
    env = RoomsEnv()
    env.reset(seed=0, options={"initial_state": (3.5, 2.5), "initial_subtask": "up"})
    assert env.step([1.0, 0.0])[2]
    with pytest.warns(UserWarning, match="after the episode ended"):
        env.step([0.0, 0.0])

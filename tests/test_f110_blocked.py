"""RobustF110Blocked-v0: geometry, crashes, rewards and the jump against hand-computed cases; one subtask
(K = 1) through the checkers and the evaluation; seeding; rendering; bad input; the authors' rules step by step."""

from __future__ import annotations

import dataclasses
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs import get_env_info
from robust_options.envs.env_checker import check_determinism, check_multitask_env
from robust_options.envs.f110 import BLOCKED_MODES, F110_BLOCKED_SUBTASKS, F110BlockedEnv
from robust_options.envs.f110.blocked import make_blocked_modes
from robust_options.envs.f110.dynamics import arc_length, equilibrium_speed
from robust_options.envs.f110.obstacles import F110ObstacleEnv, jump_state
from robust_options.eval import evaluate

ENV_ID = "RobustF110Blocked-v0"
UP = math.pi / 2
MODE = BLOCKED_MODES[0]
# Throttle action for u = 16 (equilibrium speed 2.4 m/s): u = 15 (a + 1); full throttle is 1.
CRUISE = 16.0 / 15.0 - 1.0
LANE = 1.25  # the middle of the lane past the blocks, x in [0.5, 2]
NO_OBSTACLE = (-0.5, -0.5)  # a centre in the box (the mode has no obstacle to place)


def start(env, state, **options):
    return env.reset(seed=0, options={"initial_subtask": 0, "initial_state": state, **options})


def controller_action(state: np.ndarray, throttle: float = 1.0) -> np.ndarray:
    """Pure pursuit of a point 2.5 m up the lane's centre line, at ``throttle``."""
    x, y, _, heading = (float(v) for v in state[:4])
    error = (math.atan2(2.5, LANE - x) - heading + math.pi) % (2 * math.pi) - math.pi
    return np.array([throttle, np.clip(2.5 * error, -1.0, 1.0)], dtype=np.float32)


class StateObservation(gym.ObservationWrapper):
    """Shows the scripted controller the env's state instead of the LiDAR (options learn from the LiDAR)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {
                "observation": gym.spaces.Box(-np.inf, np.inf, (7,), np.float64),
                "subtask": env.observation_space["subtask"],
            }
        )

    def observation(self, observation):
        return {"observation": self.env.unwrapped.state.copy(), "subtask": observation["subtask"]}


class LaneController:
    """SB3's ``predict`` over state observations, at a given throttle (u = 16 is too slow for 50 steps)."""

    def __init__(self, throttle: float = 1.0) -> None:
        self.throttle = throttle

    def predict(self, observation, deterministic: bool = True):
        """One action per row of a batch of Dict observations."""
        states = np.asarray(observation["observation"]).reshape(-1, 7)
        return np.stack([controller_action(s, self.throttle) for s in states]), None


# ----------------------------------------------------------------------------- registration and spaces


def test_registered_env_has_the_authors_settings():
    env = gym.make(ENV_ID)
    inner = env.unwrapped
    assert isinstance(inner, F110BlockedEnv) and inner.subtasks == F110_BLOCKED_SUBTASKS == ("blocked",)
    assert inner.subtask_time_limit == 50 and inner.max_episode_steps == 500 == env.spec.max_episode_steps
    assert inner.completion_bonus == 100.0 and inner.gamma == 0.99 and inner.num_beams == 1081
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)  # the throttle is on, as theirs
    space = env.observation_space["observation"]
    assert space.shape == (1082,) and space.dtype == np.float32  # ranges and the turn, no previous LiDAR
    assert (space.low[:-1] == 0.0).all() and (space.high[:-1] == 5.0).all()
    assert space.low[-1] == np.float32(-math.pi) and space.high[-1] == np.float32(math.pi)
    assert env.observation_space["subtask"] == gym.spaces.Discrete(1)
    np.testing.assert_array_equal(inner.successors, [[True]])
    assert inner.subtask_functions is None and inner.supports_naive_start
    info = get_env_info(ENV_ID)
    assert info.short_name == "f110_blocked" and info.evaluation_task_length == 25
    assert dict(info.hyperparameters["rosac"]) == dict(get_env_info("RobustF110-v0").hyperparameters["rosac"])
    assert info.hyperparameters["sac"]["batch_size"] == 128  # 1 subtask x 128


def test_geometry_is_the_authors_hall():
    # Their make_blocked at wide 4, narrow 1.5, length 15, by hand.
    left_wall = [(-2, -15), (-2, 3), (0.5, 3), (0.5, 4.5), (-2, 4.5), (-2, 18), (0.5, 18), (0.5, 19.5), (-2, 19.5)]
    np.testing.assert_array_equal(MODE.walls[0], [*left_wall, (-2, 25.5)])
    np.testing.assert_array_equal(MODE.walls[1], [(2, -15), (2, 25.5)])
    assert MODE.wall_segments.shape == (10, 4) and MODE.obstacle == () and MODE.obstacle_sweep is None
    assert MODE.obstacle_box == (-1.0, 0.0, -1.0, 0.0)
    assert MODE.start == (LANE, 0.0, UP) and MODE.goal == (LANE, 16.0, UP)
    assert MODE.start_noise == pytest.approx((0.225, 0.2, math.radians(30))) and MODE.start_speed == (2.5, 2.5)
    assert MODE.start_transition == (0.0, 0.0, UP) and MODE.goal_transition == (0.0, 15.0, UP)
    assert MODE.naive_start_region == pytest.approx((-1.7, 0.8, -0.2, 0.2, math.radians(60), math.radians(120)))
    # Goal region: |x| <= 2, y >= 15; unsafe: |x| <= 2, y <= -7.5.
    assert MODE.is_complete(1.0, 15.0) and MODE.is_complete(-2.0, 20.0) and MODE.is_complete(2.0, 15.01)
    assert not MODE.is_complete(1.0, 14.99) and not MODE.is_complete(2.01, 16.0) and not MODE.is_complete(-2.01, 16.0)
    assert MODE.is_unsafe(0.0, -7.5) and MODE.is_unsafe(1.9, -9.0) and not MODE.is_unsafe(0.0, -7.49)
    assert MODE.contains_interior(1.9, 3.5) and not MODE.contains_interior(0.0, 3.5)  # the block, not the lane
    assert MODE.contains_interior(0.0, 10.0) and not MODE.contains_interior(2.1, 0.0)
    # Other sizes scale every number.
    (small,) = make_blocked_modes(wide_width=3.0, narrow_width=1.0, length=10.0)
    np.testing.assert_array_equal(small.walls[0][:4], [(-1.5, -10), (-1.5, 2), (0.5, 2), (0.5, 3)])
    assert small.goal == (1.0, 11.0, UP) and small.start == (1.0, 0.0, UP) and small.goal_transition == (0.0, 10.0, UP)
    assert small.is_unsafe(0.0, -5.0) and not small.is_unsafe(0.0, -4.99)
    assert small.naive_start_region[:2] == pytest.approx((-1.3, 0.7))


def test_a_step_into_the_goal_region_completes_with_the_bonus_and_shifts_back_15_m():
    env = F110BlockedEnv(num_beams=11)
    start(env, (LANE, 14.9, 2.0, UP, *NO_OBSTACLE), task=["blocked", "blocked"])
    observation, reward, terminated, _, info = env.step([CRUISE, 0.0])
    assert info["subtask_completed"] and not terminated and info["next_subtask"] == 0
    # By hand: a straight step of D = 2.4 dt + (2 - 2.4)(1 - e^(-1.633 dt)) / 1.633 metres towards (1.25, 16).
    distance = 0.24 + (2.0 - 2.4) * (1.0 - math.exp(-0.1633)) / 1.633
    assert distance == pytest.approx(arc_length(2.0, equilibrium_speed(16.0), 0.1))
    assert reward == pytest.approx(-3.0 + 10.0 * distance + 100.0)
    # The authors' F110BlockedTrans: from (0, 15) at 90 deg onto (0, 0) at 90 deg, i.e. y - 15.
    speed = 2.4 + (2.0 - 2.4) * math.exp(-0.1633)
    np.testing.assert_allclose(env.state[:4], (LANE, 14.9 + distance - 15.0, speed, UP), atol=1e-12)
    assert env.state[6] == env.state[3] and observation["observation"][-1] == 0.0
    assert info["candidate_observations"].shape == (1, 12)
    np.testing.assert_array_equal(observation["observation"], info["candidate_observations"][0])
    # The completion observation is the scan at the end of the step, with the turn since the start.
    assert info["completion_observation"][-1] == 0.0


def test_the_jump_is_the_authors_rotation_about_the_transition_poses():
    """Their transition.py: offset from the source's goal transition pose, rotated by (target start
    transition heading - source goal transition heading), added to the target's start transition pose."""
    rng = np.random.default_rng(0)
    state = np.array([0.7, 15.4, 3.1, UP + 0.2, -0.3, -0.6, 1.0])
    jumped = jump_state(state, MODE, MODE, rng)
    np.testing.assert_allclose(jumped[[0, 1, 2, 3, 6]], (0.7, 0.4, 3.1, UP + 0.2, UP + 0.2), atol=1e-12)
    assert -1.0 <= jumped[4] <= 0.0 and -1.0 <= jumped[5] <= 0.0  # an obstacle centre is drawn, as theirs
    # With turned poses: goal transition (2, 3) at 0 deg, start transition (-1, 1) at 90 deg: a quarter turn.
    turned = dataclasses.replace(MODE, goal_transition=(2.0, 3.0, 0.0), start_transition=(-1.0, 1.0, UP))
    state = np.array([2.5, 3.2, 1.0, 0.1, -0.3, -0.6, 0.0])
    jumped = jump_state(state, turned, turned, rng)
    # (dx, dy) = (0.5, 0.2) turned by 90 deg is (-0.2, 0.5).
    np.testing.assert_allclose(jumped[[0, 1, 3]], (-1.0 - 0.2, 1.0 + 0.5, 0.1 + UP), atol=1e-12)
    # The nominal start and goal poses are left alone: the reward's goal point is still (1.25, 16).
    assert turned.start == MODE.start and turned.goal == MODE.goal


def test_the_blocks_stop_the_car_and_the_lane_lets_it_pass():
    env = F110BlockedEnv(num_beams=3)  # beams at -115, 0 and +115 deg
    observation, _ = start(env, (0.0, 1.5, 2.0, UP, *NO_OBSTACLE))
    assert observation["observation"][1] == pytest.approx(1.5, abs=1e-6)  # to the block's bottom edge at y = 3
    for _ in range(10):
        _, reward, terminated, _, info = env.step([CRUISE, 0.0])
        if terminated:
            break
    # Stopped at the exact contact, 0.1 m below the block.
    assert info["crashed"] and reward == -100.0
    assert env.state[1] == pytest.approx(3.0 - 0.1, abs=1e-9) and env.state[0] == pytest.approx(0.0)
    # In the lane the car drives past the block, and 0.15 m from the block's end at x = 0.5 too.
    for x in (LANE, 0.65):
        start(env, (x, 1.5, 2.0, UP, *NO_OBSTACLE))
        for _ in range(20):
            assert not env.step([CRUISE, 0.0])[4]["crashed"]
        assert env.state[1] > 4.6 + 1.0  # past the block's top edge and its margin
    # 0.05 m from it, the car touches the corner: within 0.1 m of (0.5, 3).
    start(env, (0.55, 1.5, 2.0, UP, *NO_OBSTACLE))
    assert any(env.step([CRUISE, 0.0])[4]["crashed"] for _ in range(10))


def test_driving_back_down_the_hall_crashes():
    env = F110BlockedEnv(num_beams=11)
    start(env, (1.0, -7.3, 2.0, -UP, *NO_OBSTACLE))
    _, reward, terminated, _, info = env.step([CRUISE, 0.0])
    assert terminated and info["crashed"] and reward == -100.0 and env.state[1] < -7.5
    start(env, (1.0, -7.0, 2.0, -UP, *NO_OBSTACLE))  # 0.5 m short: the step stays above -7.5
    assert not env.step([CRUISE, 0.0])[4]["crashed"]


def test_the_controller_repeats_the_one_subtask():
    env = F110BlockedEnv(num_beams=61)
    completions = 0
    for seed in range(3):
        env.reset(seed=seed, options={"task": ["blocked"] * 3})
        for _ in range(150):
            _, _, terminated, truncated, info = env.step(controller_action(env.state))
            completions += info["subtask_completed"]
            assert not info["crashed"]
            if terminated or truncated:
                break
        assert terminated and info["is_success"] and env.history == [0, 0, 0]
    assert completions == 9
    # At u = 16 (2.4 m/s) the 15 m take more than the 50 steps allowed.
    env.reset(seed=0, options={"task": ["blocked"]})
    for _ in range(50):
        _, _, terminated, truncated, info = env.step(controller_action(env.state, throttle=CRUISE))
    assert truncated and info["subtask_timed_out"] and not info["is_success"] and env.subtasks_completed == 0


def test_start_states_are_the_authors_distribution():
    env = F110BlockedEnv(num_beams=3)
    states = []
    for seed in range(300):
        observation, _ = env.reset(seed=seed)
        assert observation["observation"][-1] == 0.0 and int(observation["subtask"]) == 0
        states.append(env.state.copy())
    states = np.array(states)
    assert (np.abs(states[:, 0] - LANE) <= 0.225).all() and (np.abs(states[:, 1]) <= 0.2).all()
    assert (np.abs(states[:, 3] - UP) <= math.radians(30)).all() and (states[:, 6] == states[:, 3]).all()
    assert states[:, 2].min() < 0.3 and states[:, 2].max() > 4.7 and (states[:, 2] <= 5.0).all()
    assert ((states[:, 4:6] >= -1.0) & (states[:, 4:6] <= 0.0)).all()
    # NAIVE's: the authors' reset with cegrl.py's supplemented start region, 9 times in 10.
    env.reset(seed=0)
    naive = np.array([env.sample_naive_initial_state(0) for _ in range(400)])
    in_region = (naive[:, 0] >= -1.7) & (naive[:, 0] <= 0.8) & (np.abs(naive[:, 1]) <= 0.2)
    assert 0.85 < in_region.mean() < 0.95
    assert naive[in_region, 3].min() >= math.radians(60) and naive[in_region, 3].max() <= math.radians(120)
    for state in naive[:20]:
        env.reset(options={"initial_state": state})


# ----------------------------------------------------------------------------- checkers, seeding, frames


def test_checkers_pass_without_warnings_and_seeding_is_deterministic():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(gym.make(ENV_ID, num_beams=61).unwrapped)
        gym_check_env(gym.make(ENV_ID, num_beams=61, render_mode="rgb_array").unwrapped, skip_render_check=False)
        sb3_check_env(gym.make(ENV_ID, num_beams=61).unwrapped, warn=True)
        sb3_check_env(gym.make(ENV_ID, num_beams=61, action="steering", range_noise=0.02).unwrapped, warn=True)
        # One subtask, no policy: random actions complete nothing, the completing move checks the jump.
        assert check_multitask_env(gym.make(ENV_ID, num_beams=61), steps=200) == 1
    assert [str(w.message) for w in caught] == []
    env = gym.make(ENV_ID, num_beams=61)
    assert check_multitask_env(env, policy=lambda observation: controller_action(env.unwrapped.state), steps=300) >= 5
    check_determinism(gym.make(ENV_ID, num_beams=61, range_noise=0.05), seed=3)
    first, second = (F110BlockedEnv(num_beams=31) for _ in range(2))
    a, b = first.reset(seed=4)[0], second.reset(seed=4)[0]
    np.testing.assert_array_equal(a["observation"], b["observation"])
    np.testing.assert_array_equal(first.state, second.state)
    assert not np.array_equal(first.reset(seed=5)[0]["observation"], b["observation"])


def test_frames_show_hall_blocks_regions_car_and_path():
    env = F110BlockedEnv(render_mode="rgb_array", num_beams=61)
    start(env, (LANE, 13.0, 2.0, UP, *NO_OBSTACLE))
    first = env.render()
    assert first.shape == (800, 400, 3) and first.dtype == np.uint8  # 11 m by 22 m
    colours = {tuple(c) for c in first.reshape(-1, 3)}
    # walls, car, rays, goal region, floor, start; the unsafe region (y <= -7.5) lies below the frame.
    assert {(20, 20, 20), (210, 30, 30), (240, 150, 40), (150, 205, 150), (245, 245, 245), (140, 170, 230)} <= colours
    for _ in range(4):
        env.step([CRUISE, 0.0])
    later = env.render()
    assert not np.array_equal(first, later) and (later == (40, 90, 200)).all(axis=-1).any()  # the path
    assert F110BlockedEnv(num_beams=3).render() is None


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("initial_state", "message"),
    [
        ((LANE, 0.0, 2.5), "4, 6 or 7 values"),
        ((LANE, 0.0, 6.0, 1.0), "speed"),
        ((0.0, 3.5, 2.5, 1.0), "outside the drivable area"),  # inside the block
        ((2.5, 0.0, 2.5, 1.0), "outside the drivable area"),
        ((1.95, 0.0, 2.5, 1.0), "within 0.1 m of a wall"),
        ((0.0, -8.0, 2.5, 1.0), "unsafe region"),
        ((LANE, 15.5, 2.5, 1.0), "already completes"),
        ((LANE, 0.0, 2.5, 1.0, 0.5, -0.5), "obstacle box"),
    ],
)
def test_bad_initial_states(initial_state, message):
    with pytest.raises(ValueError, match=message):
        start(F110BlockedEnv(num_beams=3), initial_state)


def test_bad_arguments():
    with pytest.raises(ValueError, match="narrow_width"):
        make_blocked_modes(wide_width=1.5, narrow_width=1.5)
    with pytest.raises(ValueError, match="length"):
        make_blocked_modes(length=0.0)
    with pytest.raises(ValueError, match="unknown subtask"):
        F110BlockedEnv(initial_subtask="left")
    with pytest.raises(ValueError, match="successors"):
        F110BlockedEnv(successors=[[False]])
    with pytest.raises(ValueError, match=r"shape \(1, 1\)"):
        F110BlockedEnv(successors=np.ones((3, 3), dtype=bool))
    with pytest.raises(ValueError, match="goal_transition"):
        dataclasses.replace(MODE, goal_transition=(0.0, math.inf, 0.0))
    with pytest.raises(TypeError, match="observe_heading"):
        F110ObstacleEnv(BLOCKED_MODES, observe_heading="yes")
    with pytest.raises(ValueError, match=r"task\[1\]: unknown subtask 'left'"):
        F110BlockedEnv(num_beams=3).reset(options={"task": ["blocked", "left"]})


# ----------------------------------------------------------------------------- evaluation with one subtask


def test_the_adversaries_evaluate_the_one_task():
    kwargs = dict(
        length=2, n_episodes=2, seed=0, progress_bar=False, wrapper=StateObservation, env_kwargs={"num_beams": 11}
    )
    exhaustive = evaluate(LaneController(), ENV_ID, "exhaustive", **kwargs)
    assert exhaustive.success_rate == 1.0 and exhaustive.worst_task == ("blocked", "blocked")
    assert exhaustive.search["mean_task_success_rate"] == 1.0
    mcts = evaluate(LaneController(), ENV_ID, "mcts", adversary_kwargs={"n_simulations": 10}, **kwargs)
    assert mcts.success_rate == 1.0 and mcts.worst_task == ("blocked", "blocked")
    slow = evaluate(LaneController(throttle=CRUISE), ENV_ID, "random", **kwargs)
    assert slow.success_rate == 0.0


# ----------------------------------------------------------------------------- the authors' code


def test_the_authors_rules_agree_step_by_step():
    """Steps, rewards, crashes, completions, observations, starts and jumps against keyshor/rosac's
    obstacle_mode.py, f110_blocked/mode.py and transition.py, where a checkout is given (``ROSAC_REFERENCE``:
    the folder holding ``hybrid_gym/``); their imports are stubbed."""
    import importlib.util
    import os
    from pathlib import Path

    reference = os.environ.get("ROSAC_REFERENCE")
    if not reference:
        pytest.skip("set ROSAC_REFERENCE to a checkout of keyshor/rosac to compare with the authors' code")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diff_f110_blocked.py"
    spec = importlib.util.spec_from_file_location("diff_f110_blocked", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.compare(Path(reference), moves=1500, seed=1, starts=30)
    for rule, count in result["counts"].items():
        assert count["mismatches"] == count["explained"], (rule, count, result["examples"][rule])
    counts = result["counts"]
    assert counts["crash"]["compared"] == 1500 and counts["jump"]["compared"] > 50 and counts["start"]["compared"] == 90
    assert counts["geometry"]["mismatches"] == counts["start"]["mismatches"] == 0
    assert counts["completion"]["mismatches"] == counts["jump"]["mismatches"] == 0

"""RobustF110ObstacleTesting-v0: geometry, the faster motor, the reward's terms and the jump against
hand-computed cases; checkers; seeding; rendering; bad input; evaluation with the search adversaries;
the authors' rules step by step."""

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
from robust_options.envs.f110 import F110_OBSTACLE_TESTING_SUBTASKS, TESTING_MODES, F110ObstacleTestingEnv
from robust_options.envs.f110.dynamics import arc_length, equilibrium_speed
from robust_options.envs.f110.obstacle_testing import CentreLineMode, make_obstacle_testing_modes
from robust_options.envs.f110.obstacles import jump_state
from robust_options.eval import evaluate

ENV_ID = "RobustF110ObstacleTesting-v0"
STRAIGHT, SQUARE_RIGHT, SQUARE_LEFT, SHARP_RIGHT, SHARP_LEFT, OBSTACLE = range(6)
UP = math.pi / 2
SQRT3 = math.sqrt(3.0)
# Throttle actions: u = 25 (a + 1); u = 16 (2.4 m/s) and u = 50 (9.2 m/s).
CRUISE, FULL = 16.0 / 25.0 - 1.0, 1.0
LOOKAHEAD = (1.0, 1.0, 1.0, 2.2, 2.2, 1.0)  # metres; the sharp turns must start turning early


def start(env, subtask, state, **options):
    return env.reset(seed=0, options={"initial_subtask": subtask, "initial_state": state, **options})


# ----------------------------------------------------------------------------- a scripted controller


def centre_path(state: np.ndarray, subtask: int) -> np.ndarray:
    """Waypoints along the hall's middle: up the entry, then the centre line (round the obstacle, on its wider side)."""
    x0, y0, x1, y1 = TESTING_MODES[subtask].centre_line
    if subtask == OBSTACLE:
        ox, oy = float(state[4]), float(state[5])
        passing = float(np.clip((ox - 2.0) / 2 if ox > 0 else (ox + 2.0) / 2, -0.95, 0.95))
        return np.array(
            [(0, -12), (0, -4.6), (passing, oy - 0.9), (passing, oy + 0.9), (0, max(oy + 2.6, 4.6)), (0, 20)]
        )
    return np.array([(0.0, -12.0), (x1, y1)] if subtask == STRAIGHT else [(0.0, -12.0), (x0, y0), (x1, y1)])


def controller_action(state: np.ndarray, subtask: int, throttle: float = CRUISE) -> np.ndarray:
    """Pure pursuit of the point ``LOOKAHEAD`` metres along the centre path past the car's nearest point on it."""
    x, y, _, heading = (float(v) for v in state[:4])
    path = centre_path(state, subtask)
    lengths = np.hypot(*np.diff(path, axis=0).T)
    nearest = (math.inf, 0, 0.0)
    for i, (a, b, length) in enumerate(zip(path[:-1], path[1:], lengths)):
        t = float(np.clip(np.dot((x, y) - a, b - a) / length**2, 0.0, 1.0))
        distance = float(np.hypot(*((x, y) - (a + t * (b - a)))))
        if distance < nearest[0]:
            nearest = (distance, i, t * length)
    _, i, along = nearest
    along += LOOKAHEAD[subtask]
    while i < len(lengths) - 1 and along > lengths[i]:
        along -= lengths[i]
        i += 1
    tx, ty = path[i] + (path[i + 1] - path[i]) * along / lengths[i]
    error = (math.atan2(ty - y, tx - x) - heading + math.pi) % (2 * math.pi) - math.pi
    return np.array([throttle, np.clip(2.0 * error, -1.0, 1.0)], dtype=np.float32)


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


class HallController:
    """SB3's ``predict`` over state observations; ``blind_to`` drives that subtask straight on."""

    def __init__(self, blind_to: int | None = None) -> None:
        self.blind_to = blind_to

    def predict(self, observation, deterministic: bool = True):
        """One action per row of a batch of Dict observations."""
        states = np.asarray(observation["observation"]).reshape(-1, 7)
        subtasks = np.asarray(observation["subtask"]).reshape(-1)
        actions = [
            np.array([CRUISE, 0.0], np.float32) if int(k) == self.blind_to else controller_action(s, int(k))
            for s, k in zip(states, subtasks)
        ]
        return np.stack(actions), None


# ----------------------------------------------------------------------------- registration and geometry


def test_registered_env_has_the_authors_settings():
    env = gym.make(ENV_ID)
    inner = env.unwrapped
    assert isinstance(inner, F110ObstacleTestingEnv) and inner.subtasks == F110_OBSTACLE_TESTING_SUBTASKS
    assert inner.subtasks == ("straight", "square_right", "square_left", "sharp_right", "sharp_left", "obstacle")
    assert inner.subtask_time_limit == 100 and inner.max_episode_steps == 500 == env.spec.max_episode_steps
    assert inner.completion_bonus == 100.0 and inner.gamma == 0.99 and inner.num_beams == 1081
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)  # their mode always has the throttle
    assert env.observation_space["observation"] == gym.spaces.Box(0.0, 5.0, (1081,), np.float32)
    assert env.observation_space["subtask"] == gym.spaces.Discrete(6)
    assert inner.subtask_functions is None and inner.supports_naive_start
    assert inner.max_speed == pytest.approx(9.2)
    assert inner.reward_bounds is None  # the centre-line charge has no bound (outside the halls)
    info = get_env_info(ENV_ID)
    assert info.short_name == "f110_obstacle_testing" and info.evaluation_task_length == 25
    assert dict(info.hyperparameters["rosac"]) == dict(get_env_info("RobustF110-v0").hyperparameters["rosac"])
    assert info.hyperparameters["sac"]["batch_size"] == 6 * 128


def test_geometry_is_the_authors_testing_modes():
    w = 0.75
    straight, square_right, square_left, sharp_right, sharp_left, obstacle = TESTING_MODES
    np.testing.assert_array_equal(straight.walls[0], [(-w, -10), (-w, 20)])
    np.testing.assert_array_equal(square_right.walls[1], [(w, -10), (w, -w), (10, -w)])
    np.testing.assert_array_equal(square_left.walls[0], [(-w, -10), (-w, -w), (-10, -w)])
    # Sharp right by hand: the corners at +-0.75 sqrt3 = 1.2990, the far ends at (-10 +- 1.5) / sqrt3.
    np.testing.assert_allclose(sharp_right.walls[0], [(-w, -10), (-w, 1.299038), (10, -4.907477)], atol=1e-6)
    np.testing.assert_allclose(sharp_left.walls[1], [(w, -10), (w, 1.299038), (-10, -4.907477)], atol=1e-6)
    np.testing.assert_array_equal(obstacle.walls[1], [(w, -12), (w, -5), (1.5, -3), (1.5, 3), (w, 5), (w, 12)])
    np.testing.assert_array_equal(obstacle.obstacle[0], [(0.5, 0.5), (0.5, -0.5), (-0.5, -0.5), (-0.5, 0.5)])
    assert obstacle.obstacle_box == (-w, w, -2.0, 2.0) and all(
        m.obstacle_box == (0, 0, 0, 0) for m in TESTING_MODES[:5]
    )
    assert straight.start == (0.0, 0.0, UP) and obstacle.start == (0.0, -11.0, UP)
    assert all(m.start == (0.0, -7.0, UP) for m in TESTING_MODES[1:5])
    assert all(m.start_speed == (2.5, 2.5) and m.unsafe_regions == () for m in TESTING_MODES)
    assert straight.goal == (0.0, 10.0, UP) and square_right.goal == (7.0, 0.0, 0.0)
    assert sharp_right.goal == pytest.approx((3.5 * SQRT3, -3.5, -math.pi / 6)) and obstacle.goal == (0.0, 7.0, UP)
    # Completion: y >= 10 in the straight, x >= 7 in the square right, 7 m down the sharp right's exit leg.
    assert straight.is_complete(0.7, 10.0) and not straight.is_complete(0.0, 9.99)
    assert square_right.is_complete(7.0, 0.7) and not square_right.is_complete(6.99, 0.0)
    leg = np.array([SQRT3 / 2, -0.5])  # the exit leg's direction, -30 deg
    assert sharp_right.is_complete(*(7.01 * leg)) and not sharp_right.is_complete(*(6.99 * leg))
    assert sharp_left.is_complete(*(7.01 * leg * (-1, 1))) and obstacle.is_complete(0.0, 7.0)
    # Centre lines and the regions where they count.
    assert straight.centre_line == (0.0, -5.0, 0.0, 15.0) and obstacle.centre_line == (0.0, 0.0, 0.0, 20.0)
    assert sharp_right.centre_line == pytest.approx((0.0, 0.0, 10.0, -10.0 / SQRT3))
    assert in_centre(straight, 0.7, -5.0) and not in_centre(straight, 0.0, -5.01)
    assert in_centre(square_left, -0.75, 0.5) and not in_centre(square_left, -0.74, 0.0)
    assert in_centre(obstacle, 0.0, 5.0) and not in_centre(obstacle, 0.0, 4.99)
    # Several straights get their lengths in their names.
    modes = make_obstacle_testing_modes(straight_lengths=(5.0, 12.5), hall_width=2.0)
    assert [m.name for m in modes] == ["straight_5m", "straight_12.5m", *F110_OBSTACLE_TESTING_SUBTASKS[1:]]
    assert modes[1].goal == (0.0, 12.5, UP) and modes[1].walls[0][-1].tolist() == [-1.0, 22.5]


def in_centre(mode: CentreLineMode, x: float, y: float) -> bool:
    return bool(np.all(mode.centre_region[:, :2] @ (x, y) <= mode.centre_region[:, 2]))


# ----------------------------------------------------------------------------- the motor and the reward


def test_the_motor_reaches_9_2_m_per_s():
    env = F110ObstacleTestingEnv(num_beams=3)
    start(env, STRAIGHT, (0.0, -8.0, 9.2, UP, 0.0, 0.0))
    env.step([FULL, 0.0])  # u = 50: the equilibrium speed 0.2 (50 - 4)
    assert equilibrium_speed(50.0) == pytest.approx(9.2)
    np.testing.assert_allclose(env.state[:3], (0.0, -8.0 + 0.92, 9.2), atol=1e-12)
    start(env, STRAIGHT, (0.0, -8.0, 9.1, UP))  # a speed above the later modes' 5.2 m/s is a valid start
    with pytest.raises(ValueError, match=r"speed must lie in \[0, 9.2\]"):
        start(env, STRAIGHT, (0.0, -8.0, 9.3, UP))


def test_the_reward_pays_for_progress_and_speed_and_charges_the_centre_line():
    env = F110ObstacleTestingEnv(num_beams=3)
    cruise = arc_length(2.4, 2.4, 0.1)  # 0.24 m at the equilibrium speed of u = 16
    # Outside the straight's centre region (y < -5): 5 + 10 x progress.
    start(env, STRAIGHT, (0.3, -8.0, 2.4, UP, 0.0, 0.0))
    assert env.step([CRUISE, 0.0])[1] == pytest.approx(5.0 + 10.0 * cruise)
    # Inside it, 0.3 m off the centre line x = 0: -3 x 0.3 more.
    start(env, STRAIGHT, (0.3, 2.0, 2.4, UP, 0.0, 0.0))
    assert env.step([CRUISE, 0.0])[1] == pytest.approx(5.0 + 10.0 * cruise - 3.0 * 0.3)
    # Slower than 1.5 m/s at the step's end: -30 (from 0.5 m/s with no throttle).
    slow = arc_length(0.5, 0.0, 0.1)
    start(env, STRAIGHT, (0.0, 2.0, 0.5, UP, 0.0, 0.0))
    _, reward, _, _, _ = env.step([-1.0, 0.0])
    assert env.state[2] < 1.5 and reward == pytest.approx(5.0 - 30.0 + 10.0 * slow)
    # A crash replaces all of it.
    start(env, STRAIGHT, (0.6, 2.0, 2.4, 0.0, 0.0, 0.0))
    assert env.step([CRUISE, 0.0])[1] == -100.0


def test_a_completing_step_and_the_authors_jump_by_hand():
    env = F110ObstacleTestingEnv(num_beams=11)
    start(env, STRAIGHT, (0.1, 9.9, 2.4, UP, 0.0, 0.0), task=["straight", "square_right"])
    _, reward, terminated, _, info = env.step([CRUISE, 0.0])
    d = arc_length(2.4, 2.4, 0.1)
    assert info["subtask_completed"] and not terminated
    assert reward == pytest.approx(5.0 + 10.0 * (0.1 - abs(9.9 + d - 10.0)) - 3.0 * 0.1 + 100.0)
    # Their projection: from the goal (0, 10) at 90 deg onto square_right's start (0, -7) at 90 deg.
    np.testing.assert_allclose(env.state[[0, 1, 3]], (0.1, 9.9 + d - 17.0, UP), atol=1e-12)
    # From sharp_right's goal at -30 deg: 0.2 m forward and 0.1 m right of it land 0.2 m up and 0.1 m
    # right (+x) of the obstacle hall's start; the heading turns by 90 - (-30) = 120 deg.
    gx, gy, gh = TESTING_MODES[SHARP_RIGHT].goal
    forward, right = np.array([math.cos(gh), math.sin(gh)]), np.array([math.sin(gh), -math.cos(gh)])
    x, y = np.array([gx, gy]) + 0.2 * forward + 0.1 * right
    state = np.array([x, y, 3.0, gh + 0.05, 0.0, 0.0, 0.0])
    jumped = jump_state(state, TESTING_MODES[SHARP_RIGHT], TESTING_MODES[OBSTACLE], np.random.default_rng(0))
    np.testing.assert_allclose(jumped[[0, 1, 2, 3]], (0.1, -11.0 + 0.2, 3.0, UP + 0.05), atol=1e-12)
    assert abs(jumped[4]) <= 0.75 and abs(jumped[5]) <= 2.0  # the obstacle drawn in its box


def test_the_obstacle_blocks_the_way():
    env = F110ObstacleTestingEnv(num_beams=3)
    observation, _ = start(env, OBSTACLE, (0.2, -2.0, 2.4, UP, 0.2, 0.0))
    assert observation["observation"][1] == pytest.approx(1.5, abs=1e-6)  # to its bottom edge at y = -0.5
    for _ in range(10):
        _, reward, terminated, _, info = env.step([CRUISE, 0.0])
        if terminated:
            break
    assert info["crashed"] and reward == -100.0 and env.state[1] == pytest.approx(-0.6, abs=1e-9)
    start(env, OBSTACLE, (-0.8, -2.0, 2.4, UP, 0.3, 0.0))  # beside it, in the widened hall
    for _ in range(15):
        assert not env.step([CRUISE, 0.0])[4]["crashed"]


def test_start_states_are_the_authors_distribution():
    env = F110ObstacleTestingEnv(num_beams=3)
    for seed in range(120):
        k = seed % 6
        env.reset(seed=seed, options={"initial_subtask": k})
        x, y, speed, heading, obstacle_x, obstacle_y, _ = env.state
        sx, sy, _ = TESTING_MODES[k].start
        assert abs(x - sx) <= 0.2 and abs(y - sy) <= 0.2 and 0.0 <= speed <= 5.0
        assert abs(heading - UP) <= math.radians(30)
        if k == OBSTACLE:
            assert abs(obstacle_x) <= 0.75 and abs(obstacle_y) <= 2.0
        else:
            assert obstacle_x == obstacle_y == 0.0
    # NAIVE's: their mode's one reset, the same distribution (the same draws from the same generator).
    for k in range(6):
        np.testing.assert_array_equal(
            TESTING_MODES[k].sample_naive_start(np.random.default_rng(k)),
            TESTING_MODES[k].sample_start(np.random.default_rng(k)),
        )


# ----------------------------------------------------------------------------- checkers, seeding, frames


def test_checkers_pass_without_warnings_and_seeding_is_deterministic():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(gym.make(ENV_ID, num_beams=61).unwrapped)
        gym_check_env(gym.make(ENV_ID, num_beams=61, render_mode="rgb_array").unwrapped, skip_render_check=False)
        sb3_check_env(gym.make(ENV_ID, num_beams=61).unwrapped, warn=True)
        sb3_check_env(gym.make(ENV_ID, num_beams=61, range_noise=0.02).unwrapped, warn=True)
        assert check_multitask_env(gym.make(ENV_ID, num_beams=61), steps=200) >= 6  # the completing moves
    assert [str(w.message) for w in caught] == []
    env = gym.make(ENV_ID, num_beams=61)
    policy = lambda observation: controller_action(env.unwrapped.state, int(observation["subtask"]))  # noqa: E731
    assert check_multitask_env(env, policy, steps=300) >= 5
    check_determinism(gym.make(ENV_ID, num_beams=61, range_noise=0.05), seed=3)
    first, second = (F110ObstacleTestingEnv(num_beams=31) for _ in range(2))
    a, b = first.reset(seed=4)[0], second.reset(seed=4)[0]
    np.testing.assert_array_equal(a["observation"], b["observation"])
    np.testing.assert_array_equal(first.state, second.state)
    assert not np.array_equal(first.reset(seed=5)[0]["observation"], b["observation"])


def test_frames_show_hall_obstacle_region_car_and_path():
    env = F110ObstacleTestingEnv(render_mode="rgb_array", num_beams=61)
    start(env, OBSTACLE, (0.0, -9.0, 2.4, UP, 0.3, 1.0))
    first = env.render()
    assert first.shape == (800, 400, 3) and first.dtype == np.uint8  # 10.5 m by 21 m
    colours = {tuple(c) for c in first.reshape(-1, 3)}
    assert {(20, 20, 20), (210, 30, 30), (240, 150, 40), (150, 205, 150), (245, 245, 245), (70, 70, 160)} <= colours
    for _ in range(4):
        env.step([CRUISE, 0.0])
    later = env.render()
    assert not np.array_equal(first, later) and (later == (40, 90, 200)).all(axis=-1).any()  # the path
    start(env, SQUARE_LEFT, (0.0, -5.0, 2.4, UP, 0.0, 0.0))
    assert env.render().shape == (400, 400, 3)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("subtask", "initial_state", "message"),
    [
        (STRAIGHT, (0.0, -5.0, 2.5), "4, 6 or 7 values"),
        (STRAIGHT, (1.0, -5.0, 2.5, 1.0), "outside the drivable area"),
        (OBSTACLE, (1.2, 0.0, 2.5, 1.0), "within 0.1 m of the obstacle|where subtask 'obstacle'"),
        (OBSTACLE, (0.0, 0.0, 2.5, 1.0, 0.1, 0.1), "inside the obstacle"),
        (OBSTACLE, (0.0, -8.0, 2.5, 1.0, 1.0, 0.0), "obstacle box"),
        (SHARP_RIGHT, (6.2, -3.6, 2.5, 1.0), "already completes"),
    ],
)
def test_bad_initial_states(subtask, initial_state, message):
    with pytest.raises(ValueError, match=message):
        start(F110ObstacleTestingEnv(num_beams=3), subtask, initial_state)


def test_bad_arguments():
    with pytest.raises(ValueError, match="straight_lengths"):
        make_obstacle_testing_modes(straight_lengths=())
    with pytest.raises(ValueError, match="distinct"):
        make_obstacle_testing_modes(straight_lengths=(10.0, 10.0))
    with pytest.raises(ValueError, match="hall_width"):
        make_obstacle_testing_modes(hall_width=-1.0)
    base = TESTING_MODES[STRAIGHT]
    with pytest.raises(ValueError, match="centre_line and centre_region"):
        dataclasses.replace(base, centre_line=None)
    with pytest.raises(ValueError, match="centre_region"):
        dataclasses.replace(base, centre_region=[[1.0, 0.0]])
    with pytest.raises(ValueError, match="unknown subtask"):
        F110ObstacleTestingEnv(initial_subtask="f110_obstacle")


# ----------------------------------------------------------------------------- evaluation


def test_the_search_adversaries_find_the_subtask_the_controller_fails():
    kwargs = dict(
        length=2, n_episodes=1, seed=0, progress_bar=False, wrapper=StateObservation, env_kwargs={"num_beams": 11}
    )
    robust = evaluate(HallController(), ENV_ID, "exhaustive", **kwargs)
    assert robust.success_rate == 1.0 and robust.search["mean_task_success_rate"] == 1.0
    flawed = evaluate(HallController(blind_to=SHARP_LEFT), ENV_ID, "exhaustive", **kwargs)
    assert flawed.success_rate == 0.0 and "sharp_left" in flawed.worst_task
    assert flawed.search["mean_task_success_rate"] == pytest.approx(25 / 36)  # the tasks without sharp_left
    mcts = evaluate(
        HallController(blind_to=SHARP_LEFT), ENV_ID, "mcts", adversary_kwargs={"n_simulations": 40}, **kwargs
    )
    assert mcts.success_rate == 0.0 and "sharp_left" in mcts.worst_task


# ----------------------------------------------------------------------------- the authors' code


def test_the_authors_rules_agree_step_by_step():
    """Steps, rewards, crashes, completions, observations, starts and jumps against keyshor/rosac's
    f110_obstacle_testing (mode.py, transition.py, hybrid_env.py), where a checkout is given
    (``ROSAC_REFERENCE``: the folder holding ``hybrid_gym/``); their imports are stubbed."""
    import importlib.util
    import os
    from pathlib import Path

    reference = os.environ.get("ROSAC_REFERENCE")
    if not reference:
        pytest.skip("set ROSAC_REFERENCE to a checkout of keyshor/rosac to compare with the authors' code")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diff_f110_obstacle_testing.py"
    spec = importlib.util.spec_from_file_location("diff_f110_obstacle_testing", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.compare(Path(reference), moves=1500, seed=1, starts=30)
    for rule, count in result["counts"].items():
        assert count["mismatches"] == count["explained"], (rule, count, result["examples"][rule])
    counts = result["counts"]
    assert counts["crash"]["compared"] == 1500 and counts["jump"]["compared"] > 50 and counts["start"]["compared"] == 90
    assert counts["geometry"]["mismatches"] == counts["start"]["mismatches"] == 0
    assert counts["completion"]["mismatches"] == counts["jump"]["mismatches"] == counts["reward"]["mismatches"] == 0

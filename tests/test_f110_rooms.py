"""RobustF110Rooms-v0: geometry, crashes, rewards and jumps against hand-computed cases; checkers; seeding;
rendering; bad input; evaluation with the search adversaries; the authors' rules step by step."""

from __future__ import annotations

import itertools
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
from robust_options.envs.f110 import F110_ROOMS_SUBTASKS, ROOM_MODES, F110RoomsEnv, ObstacleMode, step_car
from robust_options.envs.f110.dynamics import arc_length, equilibrium_speed
from robust_options.envs.f110.obstacles import F110ObstacleEnv, jump_state
from robust_options.envs.f110.rooms import make_room_modes
from robust_options.eval import evaluate

ENV_ID = "RobustF110Rooms-v0"
LEFT, RIGHT, UP = 0, 1, 2
UP_HEADING = math.pi / 2
# Throttle action for u = 16 (equilibrium speed 2.4 m/s): u = 15 (a + 1).
CRUISE = 16.0 / 15.0 - 1.0
CENTRE_OF_BOX = {LEFT: (0.0, -1.375), RIGHT: (0.0, -1.25), UP: (0.0, -1.25)}


def start(env, subtask, state, **options):
    return env.reset(seed=0, options={"initial_subtask": subtask, "initial_state": state, **options})


# ----------------------------------------------------------------------------- a scripted controller


def controller_action(state: np.ndarray, subtask: int, throttle: float = 0.4) -> np.ndarray:
    """Pure pursuit of waypoints chosen from the state: out of the bottom hall on the wider side of the
    bar, past it, then into the named hall (``right`` is driven up when ``subtask`` is -1)."""
    x, y, _, heading, obstacle_x, obstacle_y, _ = (float(v) for v in state)
    bias = {LEFT: 0.2, RIGHT: -0.2}.get(subtask, 0.0)  # pass on the side of the exit when the bar allows
    pass_x = obstacle_x + (-0.95 if obstacle_x > -bias else 0.95)
    if y < -2.9:
        target = (float(np.clip(pass_x, -0.4, 0.4)), -2.5)
    elif y < obstacle_y + 0.2:
        target = (pass_x, obstacle_y + 0.4)
    elif subtask == LEFT:
        target = (-2.8, 0.0) if x > -2.2 else (-7.5, 0.0)
    elif subtask == RIGHT:
        target = (2.8, 0.0) if x < 2.2 else (7.5, 0.0)
    else:
        target = (0.0, 2.8) if y < 2.2 else (0.0, 7.5)
    error = (math.atan2(target[1] - y, target[0] - x) - heading + math.pi) % (2 * math.pi) - math.pi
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


class RoomsController:
    """SB3's ``predict`` over state observations; ``avoid_right`` drives ``right`` into the up hall (a crash)."""

    def __init__(self, avoid_right: bool = False) -> None:
        self.avoid_right = avoid_right

    def predict(self, observation, deterministic: bool = True):
        """One action per row of a batch of Dict observations."""
        states = np.asarray(observation["observation"]).reshape(-1, 7)
        subtasks = np.asarray(observation["subtask"]).reshape(-1)
        chosen = [UP if (self.avoid_right and int(k) == RIGHT) else int(k) for k in subtasks]
        return np.stack([controller_action(s, k) for s, k in zip(states, chosen)]), None


# ----------------------------------------------------------------------------- registration and spaces


def test_registered_env_has_the_authors_settings():
    env = gym.make(ENV_ID)
    inner = env.unwrapped
    assert isinstance(inner, F110RoomsEnv) and inner.subtasks == F110_ROOMS_SUBTASKS == ("left", "right", "up")
    assert inner.subtask_time_limit == 50 and inner.max_episode_steps == 500 == env.spec.max_episode_steps
    assert inner.completion_bonus == 100.0 and inner.gamma == 0.99 and inner.num_beams == 1081
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)  # the throttle is on, as theirs
    space = env.observation_space["observation"]
    assert space.shape == (1082,) and space.dtype == np.float32
    assert (space.low[:-1] == 0.0).all() and (space.high[:-1] == 5.0).all()
    assert space.low[-1] == np.float32(-math.pi) and space.high[-1] == np.float32(math.pi)
    assert env.observation_space["subtask"] == gym.spaces.Discrete(3)
    # The observation depends on the random bar and the position: no relabelling functions.
    assert inner.subtask_functions is None and inner.supports_naive_start
    info = get_env_info(ENV_ID)
    assert info.short_name == "f110_rooms" and info.evaluation_task_length == 25
    assert dict(info.hyperparameters["rosac"]) == dict(get_env_info("RobustF110-v0").hyperparameters["rosac"])
    assert info.hyperparameters["sac"]["batch_size"] == 3 * 128
    assert F110RoomsEnv(action="steering", num_beams=3).action_space.shape == (1,)


def test_geometry_is_the_authors_room():
    r, w, far = 2.5, 0.75, 7.5
    for mode in ROOM_MODES:
        np.testing.assert_array_equal(mode.walls[0], [(-w, -far), (-w, -r), (-r, -r), (-r, -w), (-far, -w)])
        np.testing.assert_array_equal(mode.walls[2], [(w, far), (w, r), (r, r), (r, w), (far, w)])
        assert mode.wall_segments.shape == (16, 4) and mode.obstacle_segments.shape == (4, 4)
        assert mode.start == pytest.approx((0.0, -5.0, UP_HEADING))
        assert mode.start_noise == pytest.approx((0.15, 0.2, math.radians(30))) and mode.start_speed == (2.5, 2.5)
    left, right, up = ROOM_MODES
    assert left.obstacle_box == (-w, w, -1.5, -1.25) and right.obstacle_box == up.obstacle_box == (-w, w, -1.5, -1.0)
    assert left.goal == pytest.approx((-5.5, 0.0, math.pi)) and right.goal == pytest.approx((5.5, 0.0, 0.0))
    assert up.goal == pytest.approx((0.0, 5.5, UP_HEADING))
    # The bar is 1 m wide and 0.2 m deep.
    np.testing.assert_array_equal(np.ptp(np.concatenate(left.obstacle), axis=0), [1.0, 0.2])
    # Other sizes scale every number.
    small = make_room_modes(room_width=4.0, hall_width=1.0, hall_length=2.0)[UP]
    assert small.goal == pytest.approx((0.0, 3.2, UP_HEADING)) and small.start == pytest.approx((0.0, -3.0, UP_HEADING))
    assert small.is_complete(0.0, 3.01) and not small.is_complete(0.0, 2.99)
    assert small.is_unsafe(3.41, 0.0) and not small.is_unsafe(3.39, 0.0)


@pytest.mark.parametrize(
    ("subtask", "inside", "outside"),
    [
        (LEFT, [(-5.0, 0.0), (-6.5, 0.74), (-7.4, -0.75)], [(-4.99, 0.0), (-6.0, 0.76), (5.5, 0.0), (0.0, 5.5)]),
        (RIGHT, [(5.0, 0.0), (6.5, -0.74)], [(4.99, 0.0), (6.0, -0.76), (-5.5, 0.0)]),
        (UP, [(0.0, 5.0), (0.74, 7.0)], [(0.0, 4.99), (0.76, 6.0), (0.0, -5.5)]),
    ],
)
def test_goal_regions_begin_halfway_down_each_hall(subtask, inside, outside):
    mode = ROOM_MODES[subtask]
    assert all(mode.is_complete(*p) for p in inside) and not any(mode.is_complete(*p) for p in outside)


@pytest.mark.parametrize(
    ("subtask", "pose"),
    [(LEFT, (-4.9, 0.1, math.pi)), (RIGHT, (4.9, -0.2, 0.0)), (UP, (0.3, 4.9, UP_HEADING))],
)
def test_a_step_into_each_goal_region_completes_with_the_bonus(subtask, pose):
    env = F110RoomsEnv(num_beams=11)
    x, y, heading = pose
    start(env, subtask, (x, y, 2.0, heading, *CENTRE_OF_BOX[subtask], UP_HEADING), task=[subtask, UP])
    _, reward, terminated, _, info = env.step([CRUISE, 0.0])
    assert info["subtask_completed"] and not terminated and info["completed_subtask"] == subtask
    # By hand: a straight step of D = 2.4 dt + (2 - 2.4)(1 - e^(-1.633 dt)) / 1.633 metres.
    distance = 0.24 + (2.0 - 2.4) * (1.0 - math.exp(-0.1633)) / 1.633
    assert distance == pytest.approx(arc_length(2.0, equilibrium_speed(16.0), 0.1))
    assert reward == pytest.approx(-3.0 + 10.0 * distance + 100.0)
    assert env.current_subtask == UP  # jumped


def test_driving_into_a_wrong_hall_crashes():
    env = F110RoomsEnv(num_beams=11)
    # In `left`, 0.1 m short of 70% down the up hall: the step ends at y = 5.9 + 0.2 in the unsafe part.
    start(env, LEFT, (0.0, 5.9, 2.0, UP_HEADING, *CENTRE_OF_BOX[LEFT]))
    _, reward, terminated, _, info = env.step([CRUISE, 0.0])
    assert terminated and info["crashed"] and reward == -100.0 and env.state[1] > 6.0
    # The same step 0.4 m earlier stays short of it: safe, and no completion of `left`.
    start(env, LEFT, (0.0, 5.5, 2.0, UP_HEADING, *CENTRE_OF_BOX[LEFT]))
    _, reward, terminated, _, info = env.step([CRUISE, 0.0])
    assert not terminated and not info["crashed"] and not info["subtask_completed"]
    # `up` and `right` crash 3.5 m down the left hall; every subtask 3.5 m back down the bottom hall.
    for subtask in (RIGHT, UP):
        start(env, subtask, (-5.9, 0.0, 2.0, math.pi, *CENTRE_OF_BOX[subtask]))
        assert env.step([CRUISE, 0.0])[4]["crashed"]
    for subtask in (LEFT, RIGHT, UP):
        start(env, subtask, (0.0, -5.9, 2.0, -UP_HEADING, *CENTRE_OF_BOX[subtask]))
        assert env.step([CRUISE, 0.0])[4]["crashed"]
        assert not ROOM_MODES[subtask].is_unsafe(0.0, -5.99) and ROOM_MODES[subtask].is_unsafe(0.0, -6.0)


def test_the_bar_blocks_the_way_and_the_lidar_sees_it():
    env = F110RoomsEnv(num_beams=3)  # beams at -115, 0 and +115 deg
    bar = (0.3, -1.2)
    observation, _ = start(env, UP, (0.3, -2.2, 2.0, UP_HEADING, *bar))
    assert observation["observation"][1] == pytest.approx(-1.2 - 0.1 - (-2.2), abs=1e-6)  # to its bottom edge
    for _ in range(10):
        _, reward, terminated, _, info = env.step([CRUISE, 0.0])
        if terminated:
            break
    # Stopped at the exact contact, 0.1 m below the bar's bottom edge.
    assert info["crashed"] and reward == -100.0
    assert env.state[1] == pytest.approx(-1.2 - 0.1 - 0.1, abs=1e-9) and env.state[0] == pytest.approx(0.3)
    # 0.7 m to its right (beyond its end at 0.8 and the 0.1 m margin), the car drives past.
    start(env, UP, (0.95, -2.2, 2.0, UP_HEADING, *bar))
    for _ in range(8):
        assert not env.step([CRUISE, 0.0])[4]["crashed"]
    assert env.state[1] > -1.0


def test_the_jump_lands_where_the_authors_projection_puts_it():
    """Their transition.py: offset from the source's goal, projected on its goal heading's forward and right
    axes, placed forward (+y) and right (+x) of the target's start; heading turned by (90 deg - goal heading)."""
    rng = np.random.default_rng(0)
    cases = [
        # (source, state x, y, heading) -> (x', y', heading') computed by hand.
        (LEFT, (-5.2, 0.3, math.pi - 0.1), (0.3, -5.0 - 0.3, UP_HEADING - 0.1)),  # forward -0.3, right 0.3
        (UP, (0.2, 5.3, UP_HEADING + 0.2), (0.2, -5.0 - 0.2, UP_HEADING + 0.2)),  # forward -0.2, right 0.2
        (RIGHT, (5.1, -0.4, 0.05), (0.4, -5.0 - 0.4, UP_HEADING + 0.05)),  # forward -0.4, right 0.4
        (RIGHT, (5.8, 0.1, -0.2), (-0.1, -5.0 + 0.3, UP_HEADING - 0.2)),  # forward 0.3, right -0.1
    ]
    for source, (x, y, heading), expected in cases:
        for target in (LEFT, RIGHT, UP):
            state = np.array([x, y, 3.1, heading, 0.2, -1.3, 0.4])
            jumped = jump_state(state, ROOM_MODES[source], ROOM_MODES[target], rng)
            np.testing.assert_allclose(jumped[[0, 1, 3]], expected, atol=1e-12)
            assert jumped[2] == 3.1 and jumped[6] == jumped[3]  # speed kept; the observed turn restarts
            x_low, x_high, y_low, y_high = ROOM_MODES[target].obstacle_box
            assert x_low <= jumped[4] <= x_high and y_low <= jumped[5] <= y_high


def test_a_completion_jumps_every_candidate_with_its_own_bar():
    env = F110RoomsEnv(num_beams=61)
    state = (-4.9, 0.1, 2.0, math.pi, *CENTRE_OF_BOX[LEFT], UP_HEADING)
    before = np.array(state)
    start(env, LEFT, state, task=["left", "right"])
    observation, _, _, _, info = env.step([CRUISE, 0.0])
    walls = ROOM_MODES[LEFT].segments(*CENTRE_OF_BOX[LEFT])
    end = step_car(*before[:4], 0.0, 16.0, walls)
    expected = jump_state(
        np.array([*end[:4], *before[4:]]), ROOM_MODES[LEFT], ROOM_MODES[RIGHT], np.random.default_rng()
    )
    np.testing.assert_allclose(env.state[[0, 1, 2, 3, 6]], expected[[0, 1, 2, 3, 6]], atol=1e-12)
    candidates = info["candidate_observations"]
    assert candidates.shape == (3, 62) and (candidates[:, -1] == 0.0).all()  # the turn restarts at 0
    np.testing.assert_array_equal(observation["observation"], candidates[RIGHT])
    np.testing.assert_array_equal(env.scan(env.state, RIGHT), candidates[RIGHT][:-1])
    # The completion observation is the scan at the end of the step, with the turn since the start.
    assert info["completion_observation"][-1] == pytest.approx(math.pi - UP_HEADING)


def test_start_states_are_the_authors_distribution():
    env = F110RoomsEnv(num_beams=3)
    states = []
    for seed in range(300):
        observation, _ = env.reset(seed=seed, options={"initial_subtask": seed % 3})
        assert observation["observation"][-1] == 0.0
        states.append((seed % 3, env.state.copy()))
    for subtask, state in states:
        x, y, speed, heading, obstacle_x, obstacle_y, start_heading = state
        assert abs(x) <= 0.15 and abs(y + 5.0) <= 0.2 and 0.0 <= speed <= 5.0
        assert abs(heading - UP_HEADING) <= math.radians(30) and start_heading == heading
        x_low, x_high, y_low, y_high = ROOM_MODES[subtask].obstacle_box
        assert x_low <= obstacle_x <= x_high and y_low <= obstacle_y <= y_high
    speeds = np.array([s[2] for _, s in states])
    assert speeds.min() < 0.3 and speeds.max() > 4.7
    # NAIVE's: the authors' reset with cegrl.py's start region, 9 times in 10.
    env.reset(seed=0)
    naive = np.array([env.sample_naive_initial_state(UP) for _ in range(400)])
    in_region = (np.abs(naive[:, 0]) <= 2.0) & (naive[:, 1] >= -2.0) & (naive[:, 1] <= -1.75)
    assert 0.85 < in_region.mean() < 0.95
    assert naive[in_region, 3].min() < -0.5 and naive[in_region, 3].max() > 2.5  # headings -60 .. 240 deg
    for state in naive[:20]:
        env.reset(options={"initial_subtask": UP, "initial_state": state})


def test_checkers_pass_without_warnings_and_seeding_is_deterministic():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(gym.make(ENV_ID, num_beams=61).unwrapped)
        gym_check_env(gym.make(ENV_ID, num_beams=61, render_mode="rgb_array").unwrapped, skip_render_check=False)
        sb3_check_env(gym.make(ENV_ID, num_beams=61).unwrapped, warn=True)
        sb3_check_env(gym.make(ENV_ID, num_beams=61, action="steering", range_noise=0.02).unwrapped, warn=True)
    assert [str(w.message) for w in caught] == []
    env = gym.make(ENV_ID, num_beams=61)
    completions = check_multitask_env(
        env, policy=lambda observation: controller_action(env.unwrapped.state, int(observation["subtask"])), steps=400
    )
    assert completions >= 10
    check_determinism(gym.make(ENV_ID, num_beams=61, range_noise=0.05), seed=3)
    first, second = (F110RoomsEnv(num_beams=31) for _ in range(2))
    a, b = first.reset(seed=4)[0], second.reset(seed=4)[0]
    np.testing.assert_array_equal(a["observation"], b["observation"])
    np.testing.assert_array_equal(first.state, second.state)
    assert not np.array_equal(first.reset(seed=5)[0]["observation"], b["observation"])


def test_frames_show_room_bar_regions_car_and_path():
    env = F110RoomsEnv(render_mode="rgb_array", num_beams=61)
    start(env, LEFT, (0.0, -4.5, 2.0, UP_HEADING, 0.5, -1.3))
    first = env.render()
    assert first.shape == (400, 400, 3) and first.dtype == np.uint8
    colours = {tuple(c) for c in first.reshape(-1, 3)}
    # walls, car, rays, goal region, unsafe regions, bar, floor
    expected = {(20, 20, 20), (210, 30, 30), (240, 150, 40), (150, 205, 150), (235, 160, 160), (70, 70, 160)}
    assert expected | {(245, 245, 245)} <= colours
    for _ in range(4):
        env.step([CRUISE, 0.0])
    later = env.render()
    assert not np.array_equal(first, later) and (later == (40, 90, 200)).all(axis=-1).any()  # the path
    assert F110RoomsEnv(num_beams=3).render() is None


@pytest.mark.parametrize(
    ("initial_state", "message"),
    [
        ((0.0, -5.0, 2.5), "4, 6 or 7 values"),
        ((0.0, math.nan, 2.5, 1.0), "finite"),
        (("a", -5.0, 2.5, 1.0), "initial_state"),
        ((0.0, -5.0, 6.0, 1.0), "speed"),
        ((1.0, -5.0, 2.5, 1.0), "outside the drivable area"),
        ((3.0, 3.0, 2.5, 1.0), "outside the drivable area"),
        ((0.69, -5.0, 2.5, 1.0), "within 0.1 m of a wall"),
        ((0.0, 6.2, 2.5, 1.0), "unsafe region"),
        ((-5.2, 0.0, 2.5, 1.0), "already completes"),
        ((0.0, -1.2, 2.5, 1.0), "where subtask 'left'"),  # where a bar may be drawn
        ((0.0, -2.0, 2.5, 1.0, 1.5, -1.3), "obstacle box"),
        ((0.2, -1.4, 2.5, 1.0, 0.0, -1.4), "inside the obstacle"),
        ((0.2, -1.55, 2.5, 1.0, 0.0, -1.4), "within 0.1 m of the obstacle"),
    ],
)
def test_bad_initial_states(initial_state, message):
    env = F110RoomsEnv(num_beams=3)
    with pytest.raises(ValueError, match=message):
        start(env, LEFT, initial_state)


def test_initial_states_of_4_6_and_7_values():
    env = F110RoomsEnv(num_beams=3)
    start(env, UP, (0.0, -4.0, 2.0, 1.4))
    assert env.state[6] == pytest.approx(1.4)
    assert ROOM_MODES[UP].obstacle_box[2] <= env.state[5] <= ROOM_MODES[UP].obstacle_box[3]
    observation, _ = start(env, UP, (0.0, -4.0, 2.0, 1.4, 0.1, -1.1))
    np.testing.assert_allclose(env.state[4:], (0.1, -1.1, 1.4))
    observation, _ = start(env, UP, (0.0, -4.0, 2.0, 1.4 + 2 * math.pi, 0.1, -1.1, 1.0))
    assert env.state[3] == pytest.approx(1.4) and observation["observation"][-1] == pytest.approx(0.4)


def test_bad_arguments():
    with pytest.raises(ValueError, match="action"):
        F110RoomsEnv(action="throttle")
    with pytest.raises(ValueError, match="num_beams"):
        F110RoomsEnv(num_beams=0)
    with pytest.raises(ValueError, match="range_noise"):
        F110RoomsEnv(range_noise=-1.0)
    with pytest.raises(ValueError, match="unknown subtask"):
        F110RoomsEnv(initial_subtask="down")
    with pytest.raises(ValueError, match="hall_width"):
        make_room_modes(room_width=1.0, hall_width=1.5)
    with pytest.raises(ValueError, match="room_width"):
        make_room_modes(room_width=-5.0)
    with pytest.raises(TypeError, match="modes"):
        F110ObstacleEnv(ROOM_MODES[0])
    with pytest.raises(TypeError, match="modes"):
        F110ObstacleEnv([])
    with pytest.raises(ValueError, match="state must be the 7 values"):
        F110RoomsEnv(num_beams=3).scan((0.0, -5.0, 2.0, 1.0), "up")
    base = dict(
        name="m", walls=[[(0, 0), (1, 0)]], obstacle=[], obstacle_box=(0, 0, 0, 0), start=(0, 0, 0),
        start_noise=(0, 0, 0), start_speed=(1, 1), goal=(1, 0, 0), goal_region=[[1, 0, 1]], unsafe_regions=[],
        interior=[(0, 0), (1, 0), (1, 1)], view=(0, 1, 0, 1),
    )  # fmt: skip
    assert ObstacleMode(**base).obstacle_sweep is None
    for change, message in [
        (dict(obstacle_box=(1, 0, 0, 0)), "obstacle_box"),
        (dict(goal_region=[[1, 0]]), "goal_region"),
        (dict(start_speed=(1, 5)), "start_speed"),
        (dict(walls=[[(0, 0)]]), r"walls\[0\]"),
        (dict(view=(1, 0, 0, 1)), "view"),
        (dict(naive_start_probability=2.0), "naive_start_probability"),
    ]:
        with pytest.raises(ValueError, match=message):
            ObstacleMode(**{**base, **change})


def test_a_mode_of_one_s_own():
    """The machinery is data: a straight corridor with a wide box of an obstacle and a wrong way behind."""
    corridor = ObstacleMode(
        name="corridor",
        walls=[[(-1.0, -6.0), (-1.0, 6.0)], [(1.0, -6.0), (1.0, 6.0)]],
        obstacle=[[(-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)]],
        obstacle_box=(-0.4, 0.4, 0.0, 0.0),
        start=(0.0, -4.0, UP_HEADING),
        start_noise=(0.1, 0.1, 0.1),
        start_speed=(2.0, 0.5),
        goal=(0.0, 5.0, UP_HEADING),
        goal_region=[[0.0, -1.0, -4.0]],
        unsafe_regions=[[[0.0, 1.0, -5.0]]],
        interior=[(-1.0, -6.0), (1.0, -6.0), (1.0, 6.0), (-1.0, 6.0)],
        view=(-3.0, 3.0, -6.0, 6.0),
    )
    env = F110ObstacleEnv([corridor], num_beams=5, render_mode="rgb_array")
    assert check_multitask_env(env) >= 1  # its completing move
    start(env, 0, (0.0, -0.55, 2.0, UP_HEADING, 0.0, 0.0))
    assert env.step([CRUISE, 0.0])[4]["crashed"]  # into the box
    assert env.state[1] == pytest.approx(-0.4)  # at the contact, 0.1 m below it
    assert env.render().shape == (800, 400, 3)


# ----------------------------------------------------------------------------- evaluation


def test_the_search_adversaries_find_the_subtask_the_controller_fails():
    kwargs = dict(
        length=2, n_episodes=2, seed=0, progress_bar=False, wrapper=StateObservation, env_kwargs={"num_beams": 11}
    )
    robust = evaluate(RoomsController(), ENV_ID, "exhaustive", **kwargs)
    assert robust.success_rate == 1.0 and robust.search["mean_task_success_rate"] == 1.0
    flawed = evaluate(RoomsController(avoid_right=True), ENV_ID, "exhaustive", **kwargs)
    tasks = list(itertools.product(F110_ROOMS_SUBTASKS, repeat=2))
    without_right = np.mean(["right" not in task for task in tasks])  # 4 of 9 tasks
    assert flawed.success_rate == 0.0 and "right" in flawed.worst_task
    assert flawed.search["mean_task_success_rate"] == pytest.approx(without_right)
    mcts = evaluate(RoomsController(avoid_right=True), ENV_ID, "mcts", adversary_kwargs={"n_simulations": 30}, **kwargs)
    assert mcts.success_rate == 0.0 and "right" in mcts.worst_task


# ----------------------------------------------------------------------------- the authors' code


def test_the_authors_rules_agree_step_by_step():
    """Steps, rewards, crashes, completions, observations, starts and jumps against keyshor/rosac's
    obstacle_mode.py, f110_rooms/mode.py and transition.py, where a checkout is given (``ROSAC_REFERENCE``:
    the folder holding ``hybrid_gym/``); their imports are stubbed."""
    import importlib.util
    import os
    from pathlib import Path

    reference = os.environ.get("ROSAC_REFERENCE")
    if not reference:
        pytest.skip("set ROSAC_REFERENCE to a checkout of keyshor/rosac to compare with the authors' code")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diff_f110_rooms.py"
    spec = importlib.util.spec_from_file_location("diff_f110_rooms", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.compare(Path(reference), moves=1500, seed=1, starts=30)
    # Every mismatch is one the authors' code itself undoes when run in float64 or with finer sampling.
    for rule, count in result["counts"].items():
        assert count["mismatches"] == count["explained"], (rule, count, result["examples"][rule])
    counts = result["counts"]
    assert counts["crash"]["compared"] == 1500 and counts["jump"]["compared"] > 50 and counts["start"]["compared"] == 90
    assert counts["geometry"]["mismatches"] == counts["start"]["mismatches"] == counts["end pose"]["mismatches"] == 0
    assert counts["reward"]["mismatches"] == counts["completion"]["mismatches"] == counts["jump"]["mismatches"] == 0
    assert any("raises TypeError" in note for note in result["notes"])

"""RobustRooms-v0: geometry, rewards and jumps against hand-computed cases; external checkers."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs.env_checker import check_subtask_functions
from robust_options.envs.rooms import ROOMS_LAYOUT, RoomsEnv
from rooms_controller import safe_action

LEFT, RIGHT, UP = 0, 1, 2
UP_ACTION = [1.0, 1.0]  # speed 1, heading pi/2
RIGHT_ACTION = [1.0, 0.0]
LEFT_ACTION = [-1.0, 0.0]  # backwards along heading 0
DOWN_ACTION = [-1.0, 1.0]


def start(env: RoomsEnv, position, subtask, **options):
    return env.reset(seed=0, options={"initial_state": position, "initial_subtask": subtask, **options})


def run(env: RoomsEnv, actions):
    """Step through ``actions``; return the list of (position, reward, terminated, truncated, info)."""
    out = []
    for action in actions:
        _, reward, terminated, truncated, info = env.step(action)
        out.append((env.state.copy(), reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def distance_reward(position, subtask):
    centre = [(-5.0, 0.0), (5.0, 0.0), (0.0, 5.0)][subtask]
    return -math.hypot(centre[0] - position[0], centre[1] - position[1]) / 10.0


# ----------------------------------------------------------------------------- external checkers
def test_gymnasium_check_env_passes_without_warnings():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("RobustRooms-v0", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_sb3_check_env_passes_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gym.make("RobustRooms-v0").unwrapped, warn=True)


def test_make_with_module_prefix_and_spaces():
    env = gym.make("robust_options:RobustRooms-v0")
    assert isinstance(env.unwrapped, RoomsEnv)
    assert env.unwrapped.subtasks == ("left", "right", "up")
    assert env.observation_space["observation"].shape == (2,)
    assert env.observation_space["subtask"].n == 3
    assert env.action_space.shape == (2,)


# ----------------------------------------------------------------------------- exits
def test_up_exit_by_straight_path():
    env = RoomsEnv(initial_subtask=UP)
    start(env, (0.5, -4.0), UP, task=["up", "left"])
    steps = run(env, [[0.95, 1.0]] * 12)
    # y: -4 + 0.95 k; first y > 5 at k = 10 (y = 5.5).
    assert len(steps) == 12 or steps[-1][2] or steps[-1][3]
    completion = next(i for i, s in enumerate(steps) if s[4]["subtask_completed"])
    assert completion == 9
    _, reward, terminated, _, info = steps[completion]
    assert not terminated
    assert reward == pytest.approx(distance_reward((0.5, 5.5), UP) + 25.0)
    np.testing.assert_allclose(info["completion_observation"] * 6, (0.5, 5.5), atol=1e-5)
    np.testing.assert_allclose(steps[completion][0], (0.5, -4.5), atol=1e-12)  # jumped: y - 10
    for k in range(completion):
        assert steps[k][1] == pytest.approx(distance_reward((0.5, -4.0 + 0.95 * (k + 1)), UP))


def test_left_exit_by_straight_path():
    env = RoomsEnv()
    start(env, (0.5, 0.5), LEFT, task=["left", "up"])
    steps = run(env, [LEFT_ACTION] * 7)
    # x: 0.5 - k; the first x < -5 is k = 6 (x = -5.5).
    completion = [i for i, s in enumerate(steps) if s[4]["subtask_completed"]]
    assert completion == [5]
    assert steps[5][1] == pytest.approx(distance_reward((-5.5, 0.5), LEFT) + 25.0)
    np.testing.assert_allclose(steps[5][0], (0.5, 5.5 - 10.0), atol=1e-12)  # (y, -x) then y - 10


def test_right_exit_by_straight_path():
    env = RoomsEnv()
    start(env, (0.5, -0.5), RIGHT, task=["right", "up"])
    steps = run(env, [RIGHT_ACTION] * 6)
    completion = [i for i, s in enumerate(steps) if s[4]["subtask_completed"]]
    assert completion == [4]  # x = 5.5
    assert steps[4][1] == pytest.approx(distance_reward((5.5, -0.5), RIGHT) + 25.0)
    np.testing.assert_allclose(steps[4][0], (0.5, 5.5 - 10.0), atol=1e-12)  # (-y, x) then y - 10


def test_completion_needs_the_far_half_of_the_passage():
    env = RoomsEnv()
    start(env, (0.5, 3.9), UP)
    _, _, _, _, info = env.step([1.0, 1.0])  # y = 4.9: inside the passage, not yet beyond 5
    assert not info["subtask_completed"]
    _, reward, _, _, info = env.step([0.2, 1.0])  # y = 5.1
    assert info["subtask_completed"]
    assert reward == pytest.approx(distance_reward((0.5, 5.1), UP) + 25.0)


def test_completing_another_subtask_s_exit_is_not_a_completion():
    env = RoomsEnv()
    start(env, (0.5, 3.9), LEFT)  # in subtask left, drive out of the up exit
    steps = run(env, [[1.0, 1.0], [1.0, 1.0]])
    assert not any(s[4]["subtask_completed"] for s in steps)
    assert not steps[-1][2]


# ----------------------------------------------------------------------------- walls and obstacle
@pytest.mark.parametrize(
    ("position", "action"),
    [
        ((3.5, 2.5), RIGHT_ACTION),  # right wall above the door
        ((-3.5, -2.5), LEFT_ACTION),  # left wall below the door
        ((2.5, 3.5), UP_ACTION),  # top wall right of the door
        ((-2.5, -3.5), DOWN_ACTION),  # bottom wall left of the door
    ],
)
def test_walls_outside_doors_crash(position, action):
    env = RoomsEnv()
    start(env, position, UP)
    _, reward, terminated, truncated, info = env.step(action)
    assert terminated and not truncated and info["crashed"]
    new = np.asarray(position) + np.asarray(
        [action[0] * math.cos(action[1] * math.pi / 2), action[0] * math.sin(action[1] * math.pi / 2)]
    )
    assert reward == pytest.approx(distance_reward(new, UP) - 25.0)


def test_leaving_the_cell_crashes():
    env = RoomsEnv()
    start(env, (0.5, -5.5), UP)
    _, _, terminated, _, info = env.step(DOWN_ACTION)  # to y = -6.5, below the cell
    assert terminated and info["crashed"]


def test_door_passages_are_free():
    env = RoomsEnv()
    start(env, (0.5, -4.0), UP)
    _, _, terminated, _, _ = env.step(DOWN_ACTION)  # down into the bottom passage, y = -5
    assert not terminated
    start(env, (3.5, 0.5), UP)
    _, _, terminated, _, _ = env.step(RIGHT_ACTION)  # into the right passage
    assert not terminated


def test_obstacle_bars_crash():
    env = RoomsEnv()
    start(env, (-1.5, -2.5), UP)
    _, _, terminated, _, info = env.step(DOWN_ACTION)  # through the horizontal bar y = -3
    assert terminated and info["crashed"]
    start(env, (0.5, -4.5), UP)
    _, _, terminated, _, _ = env.step(LEFT_ACTION)  # through the vertical bar x = 0
    assert terminated


class OpenRoomsEnv(RoomsEnv):
    """Rooms without the obstacle, and whose ``up`` exit left of the door's middle jumps to a trap."""

    layout = ROOMS_LAYOUT._replace(
        obstacles=np.zeros((0, 4)), trap_below_x=np.array([-math.inf, -math.inf, 0.0]), trap=np.array([-6.0, -6.0])
    )


def test_a_layout_of_ones_own_drives_moves_jumps_and_relabelling():
    env = OpenRoomsEnv()
    start(env, (-1.5, -2.5), UP)
    _, _, terminated, _, info = env.step(DOWN_ACTION)  # where Rooms' horizontal bar was: free
    assert not terminated and not info["crashed"]
    assert RoomsEnv.layout.obstacles.shape == (2, 4)  # Rooms itself is unchanged
    # up through the door's left half lands on the trap; through its right half, in the next bottom door.
    for x, expected in ((-0.5, (-6.0, -6.0)), (0.5, (0.5, -4.5))):
        obs, _ = start(env, (x, 4.5), UP)
        _, _, _, _, info = env.step(UP_ACTION)
        assert info["subtask_completed"]
        jumped = env.subtask_functions.jump(info["completion_observation"][None], UP, 0)[0] * 6
        np.testing.assert_allclose(jumped, expected, atol=1e-5)
    check_subtask_functions(OpenRoomsEnv(), steps=200)


def test_side_lane_is_entered_from_the_left_half_and_left_only_to_the_west():
    env = RoomsEnv()
    start(env, (-0.5, -4.5), UP)
    steps = run(env, [UP_ACTION])  # into the lane, y = -3.5
    assert not steps[-1][2]
    # Up out of the lane crosses the horizontal bar; east crosses the vertical bar.
    for action in (UP_ACTION, RIGHT_ACTION):
        start(env, (-0.5, -3.5), UP)
        assert env.step(action)[2]
    # West, then up around the bar's end, is safe.
    start(env, (-0.5, -3.5), UP)
    steps = run(env, [LEFT_ACTION, LEFT_ACTION, LEFT_ACTION, UP_ACTION, UP_ACTION])
    assert not any(s[2] for s in steps)
    np.testing.assert_allclose(steps[-1][0], (-3.5, -1.5), atol=1e-12)


def test_corner_cuts_crash():
    # The reference's example: both end points are clear, the segment crosses the vertical bar.
    assert ROOMS_LAYOUT.point_is_free(0.2, -3.2) and ROOMS_LAYOUT.point_is_free(-0.3, -2.9)
    assert not ROOMS_LAYOUT.segment_is_safe(0.2, -3.2, -0.3, -2.9)
    # A wall corner: from the top passage into the room, cutting the corner at (1, 4).
    assert ROOMS_LAYOUT.point_is_free(0.9, 4.5) and ROOMS_LAYOUT.point_is_free(1.6, 3.8)
    assert not ROOMS_LAYOUT.segment_is_safe(0.9, 4.5, 1.6, 3.8)
    env = RoomsEnv()
    start(env, (0.2, -3.2), UP)
    dx, dy = -0.5, 0.3
    speed = -math.hypot(dx, dy)  # moving west-ish: backwards along the mirrored heading
    heading = math.atan2(-dy, -dx) / (math.pi / 2)
    _, _, terminated, _, info = env.step([speed, heading])
    np.testing.assert_allclose(env.state, (-0.3, -2.9), atol=1e-9)
    assert terminated and info["crashed"]


def test_touching_a_wall_face_from_inside_is_safe():
    assert ROOMS_LAYOUT.segment_is_safe(2.0, 3.5, 2.5, 4.0)  # ends on the wall line y = 4
    assert ROOMS_LAYOUT.segment_is_safe(-4.0, 2.0, -4.0, 3.0)  # slides along the left wall line


def _free_oracle(x: float, y: float) -> bool:
    """Independent point test: interior or a door passage, and not on an obstacle bar."""
    in_rect = (abs(x) <= 4 and abs(y) <= 4) or (abs(x) <= 1 and 4 <= abs(y) <= 6) or (abs(y) <= 1 and 4 <= abs(x) <= 6)
    on_bar = (y == -3.0 and -3 <= x <= 0) or (x == 0.0 and -6 <= y <= -3)
    return in_rect and not on_bar


def _crosses_bar(x0, y0, x1, y1) -> bool:
    """Independent obstacle test by orientation (general position)."""

    def orient(ax, ay, bx, by, cx, cy):
        return np.sign((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))

    for ax, ay, bx, by in ((-3.0, -3.0, 0.0, -3.0), (0.0, -6.0, 0.0, -3.0)):
        if orient(x0, y0, x1, y1, ax, ay) != orient(x0, y0, x1, y1, bx, by) and orient(
            ax, ay, bx, by, x0, y0
        ) != orient(ax, ay, bx, by, x1, y1):
            return True
    return False


coordinate = st.floats(min_value=-6.5, max_value=6.5, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(coordinate, coordinate, st.floats(-1, 1), st.floats(-1, 1))
def test_segment_test_agrees_with_dense_sampling(x0, y0, dx, dy):
    x1, y1 = x0 + dx, y0 + dy
    corners = np.array(
        [(sx * 1.0, sy * 4.0) for sx in (-1, 1) for sy in (-1, 1)]
        + [(sx * 4.0, sy * 1.0) for sx in (-1, 1) for sy in (-1, 1)]
        + [(-3.0, -3.0), (0.0, -3.0), (0.0, -6.0)]
    )
    # Skip segments grazing a corner or an end of a bar, where sampling cannot decide.
    p, d = np.array([x0, y0]), np.array([dx, dy])
    t = np.clip(((corners - p) @ d) / max(d @ d, 1e-300), 0, 1)
    if np.min(np.linalg.norm(p + t[:, None] * d - corners, axis=1)) < 1e-3:
        return
    samples = np.linspace(0.0, 1.0, 4001)
    sampled_free = all(_free_oracle(x0 + s * dx, y0 + s * dy) for s in samples)
    expected = sampled_free and not _crosses_bar(x0, y0, x1, y1)
    assert ROOMS_LAYOUT.segment_is_safe(x0, y0, x1, y1) == expected


# ----------------------------------------------------------------------------- jumps
@pytest.mark.parametrize(
    ("subtask", "exit_position", "expected"),
    [
        (UP, (0.4, 5.5), (0.4, -4.5)),
        (UP, (-0.4, 5.2), (-0.4, -4.8)),  # left half of the up exit: lands in the side lane
        (LEFT, (-5.5, 0.3), (0.3, -4.5)),
        (LEFT, (-5.2, -0.6), (-0.6, -4.8)),
        (RIGHT, (5.5, -0.3), (0.3, -4.5)),
        (RIGHT, (5.2, 0.6), (-0.6, -4.8)),  # leaving right above the middle: the side lane
    ],
)
def test_jumps_map_positions(subtask, exit_position, expected):
    env = RoomsEnv()
    jumped = env._jump(np.asarray(exit_position), subtask, 0)
    np.testing.assert_allclose(jumped, expected, atol=1e-12)
    np.testing.assert_allclose(
        env.subtask_functions.jump(np.asarray(exit_position) / 6, subtask, 0) * 6, [expected], atol=1e-5
    )


def test_leaving_right_above_the_middle_lands_in_the_side_lane():
    env = RoomsEnv()
    start(env, (4.6, 0.6), RIGHT, task=["right", "right"])
    _, _, _, _, info = env.step([0.8, 0.0])  # to (5.4, 0.6)
    assert info["subtask_completed"] and info["next_subtask"] == RIGHT
    np.testing.assert_allclose(env.state, (-0.6, -4.6), atol=1e-12)
    # Up into the lane is safe; further up hits the bar: the trap.
    assert not env.step([1.0, 1.0])[2]
    np.testing.assert_allclose(env.state, (-0.6, -3.6), atol=1e-12)
    assert env.step([1.0, 1.0])[2]


def test_start_distribution():
    env = RoomsEnv()
    xs = []
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        x, y = env.state
        assert y == -4.0 and 0.0 <= x <= 1.0
        np.testing.assert_allclose(obs["observation"], env.state / 6, rtol=1e-6)
        xs.append(x)
    assert 0.4 < np.mean(xs) < 0.6
    naive = np.array([env.sample_naive_initial_state(0) for _ in range(500)])
    assert naive[:, 0].min() >= -1 and naive[:, 0].max() <= 1 and naive[:, 0].min() < -0.8
    assert naive[:, 1].min() >= -5 and naive[:, 1].max() <= -4


# ----------------------------------------------------------------------------- relabelling
def test_subtask_functions_match_the_env_for_every_subtask():
    # Along real trajectories (the controller's, and random actions that crash), by the contract checker...
    check_subtask_functions(RoomsEnv(), safe_action, steps=300)
    check_subtask_functions(RoomsEnv(), steps=300)
    # ...and from random positions in every subtask.
    env = RoomsEnv(max_episode_steps=None, subtask_time_limit=None)
    functions = env.subtask_functions
    rng = np.random.default_rng(0)
    for _ in range(300):
        position = rng.uniform(-4, 4, size=2)
        action = rng.uniform(-1, 1, size=2)
        for subtask in range(3):
            if not ROOMS_LAYOUT.point_is_free(*position) or env.subtask_functions.is_complete(position / 6, subtask)[0]:
                continue
            obs, _ = start(env, position, subtask)
            next_obs, reward, terminated, _, info = env.step(action)
            pre_jump = info["completion_observation"] if info["subtask_completed"] else next_obs["observation"]
            relabelled = functions.reward(
                obs["observation"][None], action[None], pre_jump[None], [info["crashed"]], subtask
            )
            assert relabelled[0] == pytest.approx(reward, abs=1e-5)
            assert functions.is_complete(pre_jump[None], subtask)[0] == info["subtask_completed"]
            if info["subtask_completed"]:
                np.testing.assert_allclose(
                    functions.jump(pre_jump[None], subtask, info["next_subtask"])[0], next_obs["observation"], atol=1e-6
                )


def test_subtask_functions_broadcast_over_subtasks():
    functions = RoomsEnv().subtask_functions
    obs = np.array([[-5.5, 0.0], [5.5, 0.0], [0.0, 5.5]], dtype=np.float32) / 6
    complete = np.stack([functions.is_complete(obs, k) for k in range(3)], axis=1)
    np.testing.assert_array_equal(complete, np.eye(3, dtype=bool))
    np.testing.assert_array_equal(functions.is_complete(obs, np.arange(3)), [True, True, True])


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"task": ["left", "down"]}, "unknown subtask 'down'"),
        ({"task": []}, "at least one subtask"),
        ({"task": [0, 7]}, "out of range"),
        ({"initial_state": (0.5, -4.0, 1.0)}, "shape"),
        ({"initial_state": (5.0, 5.0)}, "inside a wall"),
        ({"initial_state": (0.0, -4.0)}, "obstacle"),
        ({"initial_state": (np.nan, 0.0)}, "finite"),
        # np.asarray(..., dtype=float) reads these as numbers: strings, bools and complex are not positions.
        ({"initial_state": ("0.5", "-4.0")}, "must be a position"),
        ({"initial_state": (True, False)}, "must be a position"),
        ({"initial_state": (0.5 + 1j, -4.0)}, "must be a position"),
        ({"initial_state": (-5.5, 0.0), "initial_subtask": "left"}, "already completes"),
        ({"initial_subtask": "sideways"}, "unknown subtask"),
        ({"max_subtasks": 0}, "positive integer"),
        ({"tsak": ["left"]}, "unknown keys"),
    ],
)
def test_bad_reset_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        RoomsEnv().reset(seed=0, options=options)


def test_task_given_as_a_string_is_a_type_error():
    with pytest.raises(TypeError, match="sequence of subtasks"):
        RoomsEnv().reset(options={"task": "left"})


@pytest.mark.parametrize(
    "action", [[np.nan, 0.0], [0.0, np.inf], [1.0, 2.0, 3.0], ["0.5", "0.5"], [True, False], [0.5 + 1j, 0.0], "ab"]
)
def test_bad_actions_raise(action):
    env = RoomsEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_out_of_range_actions_are_clipped():
    env_a, env_b = RoomsEnv(), RoomsEnv()
    start(env_a, (0.5, -4.0), UP)
    start(env_b, (0.5, -4.0), UP)
    out_a = env_a.step([5.0, 3.0])
    out_b = env_b.step([1.0, 1.0])
    np.testing.assert_array_equal(env_a.state, env_b.state)
    assert out_a[1] == out_b[1]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"subtask_time_limit": 0}, "subtask_time_limit"),
        ({"max_episode_steps": -3}, "max_episode_steps"),
        ({"gamma": 1.0}, "gamma"),
        ({"initial_subtask": "down"}, "initial_subtask"),
        ({"successors": np.ones((2, 2), bool)}, "shape"),
        ({"successors": np.array([[1, 1, 1], [0, 0, 0], [1, 1, 1]], bool)}, "no allowed successor"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_bad_constructor_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RoomsEnv(**kwargs)


# ----------------------------------------------------------------------------- rendering
def test_rgb_array_render_draws_the_room_and_the_path():
    env = gym.make("RobustRooms-v0", render_mode="rgb_array", render_size=240)
    env.reset(seed=0, options={"initial_state": (0.5, -4.0), "initial_subtask": "up"})
    before = env.render()
    for _ in range(3):
        env.step([1.0, 1.0])
    frame = env.render()
    assert frame.shape == (240, 240, 3) and frame.dtype == np.uint8
    assert not np.array_equal(before, frame)  # the path and the robot moved
    # Exit colours are present: blue (left), yellow (right), grey (up).
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert {(60, 110, 220), (235, 190, 30), (150, 150, 150), (200, 30, 30)} <= colours
    env.close()

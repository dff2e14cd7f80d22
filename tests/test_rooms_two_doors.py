"""RobustTwoDoorRooms-v0: geometry, rewards and jumps against hand-computed cases; checkers; the trap."""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs.env_checker import check_multitask_env, check_subtask_functions
from robust_options.envs.rooms_two_doors import TRAP, TwoDoorRoomsEnv
from robust_options.envs.rooms_two_doors import TWO_DOORS_LAYOUT as LAYOUT
from robust_options.eval import evaluate
from two_doors_controller import DoorPolicy

ENV_ID = "RobustTwoDoorRooms-v0"
LEFT, RIGHT, UP = 0, 1, 2
UP_ACTION = [1.0, 1.0]


def start(env: TwoDoorRoomsEnv, position, subtask, **options):
    return env.reset(seed=0, options={"initial_state": position, "initial_subtask": subtask, **options})


def test_free_space_has_two_top_doors_and_no_obstacle():
    for point in [(0.0, 0.0), (-2.0, 5.0), (2.0, 5.0), (0.0, -5.0), (-5.0, 0.0), (5.0, 0.0), (-0.5, -3.5)]:
        assert LAYOUT.point_is_free(*point), point
    # Between the top doors, beside the bottom door, beside the side doors, outside the cell, the trap corner.
    for point in [(0.0, 5.0), (-4.0, 5.0), (4.0, 5.0), (-2.0, -5.0), (-5.0, 2.0), (0.0, 6.5), TRAP]:
        assert not LAYOUT.point_is_free(*point), point
    # Rooms' L-shaped obstacle is absent: straight up from the left half of the bottom door is free.
    assert LAYOUT.segment_is_safe(-0.5, -5.5, -0.5, -2.0)
    # Through the wall between the two doors: a crash; through either door: safe.
    assert not LAYOUT.segment_is_safe(0.0, 3.9, 0.0, 4.9)
    assert LAYOUT.segment_is_safe(2.0, 3.9, 2.0, 4.9) and LAYOUT.segment_is_safe(-2.0, 3.9, -2.0, 4.9)
    # Both end points free, the segment crossing the wall left of the right door (at x = 0.8): a crash.
    assert LAYOUT.point_is_free(0.4, 3.6) and LAYOUT.point_is_free(1.4, 4.6)
    assert not LAYOUT.segment_is_safe(0.4, 3.6, 1.4, 4.6)


def test_up_through_the_right_door_completes_and_enters_the_next_bottom_door():
    env = TwoDoorRoomsEnv(initial_subtask="up")
    start(env, (2.0, 4.5), UP, task=("up", "left"))
    _, reward, terminated, _, info = env.step(UP_ACTION)
    assert info["subtask_completed"] and not terminated
    assert reward == pytest.approx(-0.5 / 10 + 25.0)  # 0.5 from the right door's goal (2, 5), plus B
    assert np.allclose(env.state, (2.0 - 2.0, 5.5 - 10.0))  # x - 2, y - 10


def test_up_through_the_left_door_completes_and_then_crashes_whatever_the_next_move():
    env = TwoDoorRoomsEnv(initial_subtask="up")
    start(env, (-2.0, 4.5), UP, task=("up", "left"))
    _, reward, terminated, _, info = env.step(UP_ACTION)
    assert info["subtask_completed"] and not terminated
    assert reward == pytest.approx(-0.5 / 10 + 25.0)  # the left door's goal (-2, 5) is as near
    assert np.allclose(env.state, TRAP)
    _, reward, terminated, _, info = env.step([0.0, 0.0])  # even standing still
    assert terminated and info["crashed"] and reward < -25.0


def test_the_trap_corner_is_a_start_state_whose_first_move_crashes():
    """AROSAC's start-state set D collects the states subtasks start in, the trap corner among them."""
    env = TwoDoorRoomsEnv()
    observation, _ = start(env, TRAP, LEFT)
    assert np.allclose(observation["observation"] * 6.0, TRAP)
    _, reward, terminated, _, info = env.step([0.5, 0.0])
    assert terminated and info["crashed"] and reward < -25.0
    with pytest.raises(ValueError, match="inside a wall"):
        start(env, (-5.9, -5.9), LEFT)  # elsewhere in the wall: refused as before


def test_left_and_right_jumps_rotate_as_on_rooms():
    env = TwoDoorRoomsEnv()
    start(env, (-4.8, 0.3), LEFT, task=("left", "up"))
    env.step([-1.0, 0.0])  # to (-5.8, 0.3)
    assert np.allclose(env.state, (0.3, 5.8 - 10.0))
    start(env, (4.8, -0.3), RIGHT, task=("right", "up"))
    env.step([1.0, 0.0])  # to (5.8, -0.3)
    assert np.allclose(env.state, (0.3, 5.8 - 10.0))


def test_up_s_reward_is_the_distance_to_the_nearer_door():
    env = TwoDoorRoomsEnv()
    start(env, (0.0, -1.0), UP)
    _, reward, *_ = env.step(UP_ACTION)  # to (0, 0): sqrt(2^2 + 5^2) from either door's goal
    assert reward == pytest.approx(-math.hypot(2.0, 5.0) / 10)
    start(env, (1.5, -1.0), UP)
    _, reward, *_ = env.step(UP_ACTION)  # to (1.5, 0): nearer the right door
    assert reward == pytest.approx(-math.hypot(0.5, 5.0) / 10)


def test_start_states_span_the_bottom_door_s_top():
    env = TwoDoorRoomsEnv()
    starts = np.array([env.reset(seed=seed)[0]["observation"] * 6.0 for seed in range(200)])
    assert np.allclose(starts[:, 1], -4.0, atol=1e-5)
    assert starts[:, 0].min() < -0.8 and starts[:, 0].max() > 0.8 and np.all(np.abs(starts[:, 0]) <= 1.0 + 1e-5)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-6.5, 6.5),
    y=st.floats(-6.5, 6.5),
    subtask=st.integers(0, 2),
    speed=st.floats(-1.0, 1.0),
    heading=st.floats(-1.0, 1.0),
)
def test_subtask_functions_agree_with_the_env(x, y, subtask, speed, heading):
    if not LAYOUT.point_is_free(x, y):
        return
    env = TwoDoorRoomsEnv()
    functions = env.subtask_functions
    if functions.is_complete(np.array([[x, y]]) / 6.0, np.array([subtask]))[0]:
        return
    observation, _ = start(env, (x, y), subtask, task=(env.subtasks[subtask], "up"))
    next_observation, reward, terminated, _, info = env.step([speed, heading])
    landed = info["completion_observation"] if info["subtask_completed"] else next_observation["observation"]
    crashed = bool(info["crashed"])
    expected = functions.reward(observation["observation"], None, landed, np.array([crashed]), np.array([subtask]))
    assert reward == pytest.approx(float(expected[0]), abs=1e-4)
    if info["subtask_completed"]:
        jumped = functions.jump(np.array([landed]), np.array([subtask]), np.array([UP]))[0]
        assert np.allclose(jumped, next_observation["observation"], atol=1e-5)


def test_checkers_pass_and_frames_render():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    sb3_check_env(gym.make(ENV_ID))
    assert check_multitask_env(gym.make(ENV_ID), policy=DoorPolicy(up_x=2.0).act) > 0
    check_subtask_functions(gym.make(ENV_ID))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (360, 360, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert {(150, 150, 150), (200, 30, 30)} <= colours  # the right (continuing) and left (trap) top doors


def test_the_exhaustive_adversary_finds_the_trap_and_the_right_door_is_robust():
    tasks = list(itertools.product(range(3), repeat=3))
    # Through the left door, `up` fails wherever another subtask follows it.
    trap_rate = np.mean([all(t[i] != UP for i in range(len(t) - 1)) for t in tasks])
    kwargs = dict(length=3, n_episodes=2, seed=0, progress_bar=False)
    trapped = evaluate(DoorPolicy(up_x=-2.0), ENV_ID, "exhaustive", **kwargs)
    robust = evaluate(DoorPolicy(up_x=2.0), ENV_ID, "exhaustive", **kwargs)
    assert robust.success_rate == 1.0 and robust.search["mean_task_success_rate"] == 1.0
    assert trapped.success_rate == 0.0 and trapped.search["mean_task_success_rate"] == pytest.approx(trap_rate)
    mcts = evaluate(DoorPolicy(up_x=-2.0), ENV_ID, "mcts", adversary_kwargs={"n_simulations": 50}, **kwargs)
    assert mcts.success_rate == 0.0 and mcts.worst_task is not None and "up" in mcts.worst_task[:-1]


def test_the_authors_rules_agree_move_by_move():
    """Crashes, rewards, completions and jumps against keyshor/rosac's rooms_two_doors/mode.py, where a
    checkout is given (``ROSAC_REFERENCE``: the folder holding ``hybrid_gym/``); its imports are stubbed."""
    import importlib.util
    import os
    from pathlib import Path

    reference = os.environ.get("ROSAC_REFERENCE")
    if not reference:
        pytest.skip("set ROSAC_REFERENCE to a checkout of keyshor/rosac to compare with the authors' code")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diff_two_doors.py"
    spec = importlib.util.spec_from_file_location("diff_two_doors", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    counts = module.compare(Path(reference), moves=5000, seed=1)["counts"]
    assert all(count["mismatches"] == 0 for count in counts.values()), counts
    assert counts["crash"]["compared"] == 5000 and counts["jump"]["compared"] > 20

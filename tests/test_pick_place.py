"""RobustPickPlace-v0: hand-set states in each final set, rewards, the growing tower, checkers, seeding, frames.

Needs the mujoco extra (``pip install robust-options[mujoco]``); skipped without it.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="RobustPickPlace-v0 needs the mujoco extra (pip install robust-options[mujoco])")
pytest.importorskip(
    "gymnasium_robotics", reason="RobustPickPlace-v0 needs the mujoco extra (pip install robust-options[mujoco])"
)

import gymnasium as gym
from gymnasium.utils.env_checker import check_env

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs.env_checker import check_multitask_env
from robust_options.envs.pick_place import (
    COMPLETION_BONUS,
    MODE_TYPES,
    OBJECT_LENGTH,
    TABLE_HEIGHT,
    PickPlaceEnv,
)
from robust_options.eval import evaluate

OPEN = (OBJECT_LENGTH, OBJECT_LENGTH)
HELD = (OBJECT_LENGTH / 2, OBJECT_LENGTH / 2)
LIFT = np.array([0.0, 0.0, 0.05])


@pytest.fixture(scope="module")
def env():
    return PickPlaceEnv()


def table(env, cube_xy):
    """Cubes on the table: cube 0 at ``cube_xy``, the others in a row behind."""
    start = env.initial_gripper_position
    objects = np.array([[start[0] - 0.12 + 0.12 * i, start[1] + 0.15, TABLE_HEIGHT] for i in range(env.num_objects)])
    objects[0] = (*cube_xy, TABLE_HEIGHT)
    return objects


def test_subtasks_and_successors_are_the_authors_modes(env):
    assert env.num_subtasks == 21
    assert env.subtasks[:7] == tuple(f"{mode}_0" for mode in MODE_TYPES)
    assert env.subtasks[7] == "MOVE_WITHOUT_OBJ_1"
    index = env.subtasks.index
    chain = ["MOVE_WITHOUT_OBJ_1", "PICK_OBJ_PT1_1", "PICK_OBJ_PT2_1", "PICK_OBJ_PT3_1"]
    chain += ["MOVE_WITH_OBJ_1", "PLACE_OBJ_PT1_1", "PLACE_OBJ_PT2_1"]
    for before, after in itertools.pairwise(chain):
        assert np.flatnonzero(env.successors[index(before)]).tolist() == [index(after)]
    # After a placement the adversary picks any cube.
    assert np.flatnonzero(env.successors[index("PLACE_OBJ_PT2_1")]).tolist() == [0, 7, 14]
    assert env.observation_space["observation"].shape == (16,)


def test_hand_set_states_in_each_final_set(env):
    c = np.array([1.30, 0.70, TABLE_HEIGHT])
    tower_xy = np.array([1.40, 0.85])
    slot = np.array([*tower_xy, TABLE_HEIGHT])  # the free slot of an empty tower
    objects = table(env, c[:2])

    def at(subtask, arm, fingers, cube, **kwargs):
        cubes = objects.copy()
        cubes[0] = cube
        return env.hand_set_state(subtask, arm, fingers, cubes, tower_position=tower_xy, **kwargs)

    entry_pt3 = at("PICK_OBJ_PT3_0", c, HELD, c)
    finals = {
        "MOVE_WITHOUT_OBJ_0": at("MOVE_WITHOUT_OBJ_0", c + LIFT, OPEN, c),
        "PICK_OBJ_PT1_0": at("PICK_OBJ_PT1_0", c, OPEN, c),
        "PICK_OBJ_PT2_0": at("PICK_OBJ_PT2_0", c, HELD, c),
        "PICK_OBJ_PT3_0": at("PICK_OBJ_PT3_0", c + LIFT, HELD, c + LIFT, goals_from=entry_pt3),
        "MOVE_WITH_OBJ_0": at("MOVE_WITH_OBJ_0", slot + 2 * LIFT, HELD, slot + 2 * LIFT),
        "PLACE_OBJ_PT1_0": at("PLACE_OBJ_PT1_0", slot + LIFT, HELD, slot + LIFT),
        "PLACE_OBJ_PT2_0": at("PLACE_OBJ_PT2_0", c + LIFT, OPEN, c),
    }
    for name, state in finals.items():
        assert env.is_final(state, name), name
        # Every other mode of the same cube has another goal: not final there (PICK_OBJ_PT3 is entered anew).
        others = [
            m for m in MODE_TYPES if f"{m}_0" != name and not (m == "PLACE_OBJ_PT2" and name.startswith("MOVE_W"))
        ]
        assert not all(env.is_final(state.with_goal(m, 0), f"{m}_0") for m in others), name
    # 2 cm off the goal is not final; a cube in the tower is.
    off = at("MOVE_WITHOUT_OBJ_0", c + LIFT + np.array([0.02, 0.0, 0.0]), OPEN, c)
    assert not env.is_final(off, "MOVE_WITHOUT_OBJ_0")
    assert env.is_final(off.with_goal("MOVE_WITHOUT_OBJ", 0, tower={0}), "MOVE_WITHOUT_OBJ_0")
    assert not entry_pt3.tower and not env.is_final(entry_pt3, "PICK_OBJ_PT3_0")


def test_rewards_on_hand_set_states(env):
    c = np.array([1.30, 0.70, TABLE_HEIGHT])
    objects = table(env, c[:2])
    state = env.hand_set_state("MOVE_WITHOUT_OBJ_0", c + 3 * LIFT, OPEN, objects)
    observation, _ = env.reset(seed=0, options={"initial_subtask": "MOVE_WITHOUT_OBJ_0", "initial_state": state})
    goal = observation["observation"][8:]
    np.testing.assert_allclose(goal[:3], c + LIFT, atol=1e-6)
    np.testing.assert_allclose(goal[3:5], OPEN)
    observation, reward, terminated, _, info = env.step(np.zeros(4))
    distance = np.linalg.norm(observation["observation"][:8] - observation["observation"][8:].astype(np.float64))
    assert not terminated and not info["subtask_completed"]
    assert reward == pytest.approx(0.02 - distance, abs=1e-5)
    # A tower cube 3 cm from its goal: unsafe, -50 more, the episode ends.
    moved = objects.copy()
    moved[1, 0] += 0.03
    base = env.hand_set_state("MOVE_WITHOUT_OBJ_0", c + 3 * LIFT, OPEN, objects, tower=(1,))
    knocked = env.hand_set_state("MOVE_WITHOUT_OBJ_0", c + 3 * LIFT, OPEN, moved, tower=(1,), goals_from=base)
    env.reset(seed=0, options={"initial_subtask": "MOVE_WITHOUT_OBJ_0", "initial_state": knocked})
    observation, reward, terminated, _, info = env.step(np.zeros(4))
    distance = np.linalg.norm(observation["observation"][:8] - observation["observation"][8:].astype(np.float64))
    assert terminated and info["crashed"] and not info["subtask_completed"]
    assert reward == pytest.approx(0.02 - distance - 50.0, abs=1e-5)


def test_a_placement_grows_the_tower_and_a_placed_cube_is_skipped(env):
    start = env.initial_gripper_position
    objects = table(env, (start[0], start[1] - 0.12))
    state = env.hand_set_state("PLACE_OBJ_PT2_0", start, OPEN, objects, tower=(0,))
    task = ["PLACE_OBJ_PT2_0", "MOVE_WITHOUT_OBJ_0", "PICK_OBJ_PT1_0", "PICK_OBJ_PT2_0"]
    env.reset(seed=0, options={"task": task, "initial_state": state})
    rewards = []
    for _ in range(3):  # cube 0 is in the tower: each of its subtasks completes on a still step
        _, reward, terminated, _, info = env.step(np.zeros(4))
        assert info["subtask_completed"] and not terminated
        rewards.append(reward)
    assert min(rewards) > COMPLETION_BONUS - 0.1
    assert env.unwrapped.state.tower == {0} and env.current_subtask == env.subtasks.index("PICK_OBJ_PT2_0")
    # The next cube's carry goal is above the tower of one: two slots up from its free slot.
    carried = env.unwrapped.state.with_goal("MOVE_WITH_OBJ", 1)
    assert carried.goal_arm[2] == pytest.approx(TABLE_HEIGHT + OBJECT_LENGTH + 0.1)
    # Leaving PLACE_OBJ_PT2 adds its cube; another jump does not.
    free = env.hand_set_state("PLACE_OBJ_PT2_2", start, OPEN, objects)
    assert env._jump(free, env.subtasks.index("PLACE_OBJ_PT2_2"), 0).tower == {2}
    assert env._jump(free, env.subtasks.index("PICK_OBJ_PT1_2"), 2).tower == frozenset()


def test_a_still_arm_above_a_resting_cube_completes_move_without_object(env):
    c = np.array([1.30, 0.70, TABLE_HEIGHT])
    state = env.hand_set_state("MOVE_WITHOUT_OBJ_0", c + LIFT, OPEN, table(env, c[:2]))
    env.reset(seed=0, options={"initial_subtask": "MOVE_WITHOUT_OBJ_0", "initial_state": state})
    _, reward, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 1.0]))
    assert info["subtask_completed"] and info["completed_subtask"] == 0 and info["next_subtask"] == 1
    assert reward > COMPLETION_BONUS + 0.01


def test_the_checkers_pass():
    env = gym.make("RobustPickPlace-v0")
    assert check_multitask_env(env, steps=150) >= 21
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # check_env's notes on the unbounded observation box
        check_env(env.unwrapped, skip_render_check=True)


def test_the_same_seed_gives_the_same_episode():
    runs = []
    for _ in range(2):
        env = PickPlaceEnv()
        observation, _ = env.reset(seed=7)
        env.action_space.seed(7)
        trace = [observation["observation"]]
        for _ in range(30):
            observation, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            trace.append(np.append(observation["observation"], [reward, observation["subtask"]]))
            if terminated or truncated:
                observation, _ = env.reset()
        runs.append(np.concatenate(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = PickPlaceEnv()
    assert not np.array_equal(other.reset(seed=8)[0]["observation"], runs[0][:16])


def test_frames_have_the_right_shape():
    env = PickPlaceEnv(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    with pytest.raises(ValueError, match="renderer must be one of"):
        PickPlaceEnv(renderer="opengl")


def test_mujoco_frames_render_headless_where_egl_exists():
    """MuJoCo's renderer in a child process (an OpenGL failure inside MuJoCo aborts the process)."""
    script = (
        "import numpy as np; from robust_options.envs.pick_place import PickPlaceEnv; "
        "env = PickPlaceEnv(render_mode='rgb_array', width=160, height=120, renderer='mujoco'); env.reset(seed=0); "
        "f = env.render(); assert f.shape == (120, 160, 3) and f.std() > 0; print('rendered')"
    )
    environment = dict(os.environ, MUJOCO_GL="egl")
    done = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True, timeout=300)
    if "rendered" not in done.stdout:
        pytest.skip(f"no EGL context here: {done.stderr.strip().splitlines()[-1:] or done.returncode}")


class StillPolicy:
    """Holds the arm still: it completes nothing from the env's starts (their cube is never on the tower)."""

    def predict(self, observation, deterministic=True):
        return np.zeros((len(observation["subtask"]), 4), dtype=np.float32), None


def test_the_search_adversaries_evaluate_on_it():
    kwargs = dict(n_episodes=1, seed=0, progress_bar=False)
    exhaustive = evaluate(StillPolicy(), "RobustPickPlace-v0", "exhaustive", length=1, **kwargs)
    assert exhaustive.success_rate == 0.0 and len(exhaustive.task_success_rates) == 21
    mcts = evaluate(
        StillPolicy(), "RobustPickPlace-v0", "mcts", length=2, adversary_kwargs={"n_simulations": 4}, **kwargs
    )
    assert mcts.success_rate == 0.0 and mcts.failures_by_kind["timeout"] >= 1 and mcts.worst_task is not None


def test_bad_arguments_name_themselves(env):
    with pytest.raises(ValueError, match="num_objects"):
        PickPlaceEnv(num_objects=9)
    with pytest.raises(ValueError, match="distance_threshold"):
        PickPlaceEnv(distance_threshold=0.0)
    with pytest.raises(ValueError, match="arm"):
        env.hand_set_state(0, [1.0, 2.0], OPEN, table(env, (1.3, 0.7)))
    with pytest.raises(ValueError, match="tower"):
        env.hand_set_state(0, [1.3, 0.7, 0.6], OPEN, table(env, (1.3, 0.7)), tower=(5,))
    with pytest.raises(ValueError, match="subtask"):
        env.hand_set_state("PICK_OBJ_PT9_0", [1.3, 0.7, 0.6], OPEN, table(env, (1.3, 0.7)))
    with pytest.raises(ValueError, match="initial_state"):
        env.reset(options={"initial_state": [0.0, 1.0]})


@pytest.mark.skipif(not os.environ.get("ROSAC_REFERENCE"), reason="ROSAC_REFERENCE (the authors' hybrid_gym) not set")
def test_the_rules_match_the_authors_code():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from diff_pick_place import compare

    report = compare(Path(os.environ["ROSAC_REFERENCE"]), samples=200, seed=0)
    assert report["unexplained"] == 0, report["mismatches"]

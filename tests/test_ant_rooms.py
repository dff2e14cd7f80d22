"""RobustAntRooms-v0: the room, final sets, crashes, rewards and jumps against hand-computed cases on set
states; the checkers; seeding; frames; bad input; evaluation; the authors' rules (with ``ROSAC_REFERENCE``)."""

from __future__ import annotations

import copy
import math
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

mujoco = pytest.importorskip(
    "mujoco", reason="RobustAntRooms-v0 needs the mujoco extra (pip install robust-options[mujoco])"
)

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env as gym_check_env  # noqa: E402

import robust_options  # noqa: E402, F401  (registers the envs)
from robust_options.envs import get_env_info  # noqa: E402
from robust_options.envs.ant_rooms import (  # noqa: E402
    ANT_ROOMS_SUBTASKS,
    NQ,
    NV,
    STATE_SIZE,
    AntRoomsEnv,
    build_ant_rooms_model,
    completes,
    healthy,
    jump_pose,
    progress_reward,
    split_state,
    wall_boxes,
    wrong_way,
)
from robust_options.envs.env_checker import check_determinism, check_multitask_env  # noqa: E402
from robust_options.eval import evaluate  # noqa: E402

ENV_ID = "RobustAntRooms-v0"
STRAIGHT, RIGHT, LEFT = range(3)
# Gymnasium's own Ant-v5 has an unbounded observation Box; its check_env says so.
UNBOUNDED = "A Box observation space (minimum|maximum) value is"


def pose(x: float, y: float, yaw_degrees: float = 0.0, z: float = 0.75, velocity=(0.0, 0.0)) -> np.ndarray:
    """``qpos`` and ``qvel`` concatenated: the ant's rest pose (joints at 0) at ``(x, y, z)``, turned by ``yaw``."""
    qpos = np.zeros(NQ)
    half = math.radians(yaw_degrees) / 2
    qpos[:7] = (x, y, z, math.cos(half), 0.0, 0.0, math.sin(half))
    qvel = np.zeros(NV)
    qvel[:2] = velocity
    return np.concatenate([qpos, qvel])


def start(env: AntRoomsEnv, subtask: int, state, **options):
    return env.reset(seed=0, options={"initial_subtask": subtask, "initial_state": state, **options})


def yaw(quaternion: np.ndarray) -> float:
    """The heading (degrees) of an upright body's orientation quaternion ``(w, x, y, z)``."""
    w, _, _, z = quaternion / np.linalg.norm(quaternion)
    return math.degrees(2.0 * math.atan2(z, w))


# ----------------------------------------------------------------------------- registration and the room


def test_registered_env_has_the_authors_settings():
    env = gym.make(ENV_ID)
    inner = env.unwrapped
    assert isinstance(inner, AntRoomsEnv) and inner.subtasks == ANT_ROOMS_SUBTASKS == ("straight", "right", "left")
    assert inner.subtask_time_limit == 500 and inner.max_episode_steps == 3000 == env.spec.max_episode_steps
    assert inner.completion_bonus == 100.0 and inner.gamma == 0.99 and inner.dt == 0.05
    assert inner.successors.all() and inner.initial_subtask is None
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (8,), np.float32)
    assert env.observation_space["observation"] == gym.spaces.Box(-np.inf, np.inf, (107,), np.float32)
    assert env.observation_space["subtask"] == gym.spaces.Discrete(3)
    assert inner.subtask_functions is None and inner.supports_naive_start
    info = get_env_info(ENV_ID)
    assert info.short_name == "ant_rooms" and info.evaluation_task_length == 5
    assert dict(info.hyperparameters["rosac"]) == dict(
        learning_rate=3e-4, ent_coef=0.1, batch_size=256, learning_starts=10_000, net_arch=[256, 256]
    )
    assert info.hyperparameters["sac"]["batch_size"] == 3 * 256


def test_importing_the_library_does_not_import_mujoco():
    code = "import sys, robust_options, robust_options.envs; assert 'mujoco' not in sys.modules, 'mujoco imported'"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_the_room_is_the_authors_walls_on_gymnasium_s_ant():
    # Each wall: two boxes 8 m long and 2 m thick beside a 4 m door (the authors' ant.xml: centres (+-6, +-6)).
    expected = {
        (-10, -2, -7, -5), (2, 10, -7, -5), (-7, -5, -10, -2), (-7, -5, 2, 10),
        (-10, -2, 5, 7), (2, 10, 5, 7), (5, 7, -10, -2), (5, 7, 2, 10),
    }  # fmt: skip
    assert {tuple(row) for row in wall_boxes().tolist()} == expected
    model = build_ant_rooms_model()
    walls = [i for i in range(model.ngeom) if model.geom(i).name.startswith("wall_")]
    assert len(walls) == 8 and all(model.geom_conaffinity[i] == 1 and model.geom_size[i][2] == 5.0 for i in walls)
    assert (model.nq, model.nv, model.nu, model.opt.timestep) == (NQ, NV, 8, 0.01)
    # The torso's centre of mass is its free joint's position (the rules read qpos; the authors, the body's com).
    data = mujoco.MjData(model)
    data.qpos[:3] = (1.5, -2.0, 0.6)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.xipos[1], (1.5, -2.0, 0.6), atol=1e-12)


def test_a_wall_stops_the_ant():
    env = AntRoomsEnv()
    # Sliding right at 4 m/s 0.6 m short of the right wall's lower half (x = 5, |y| >= 2).
    start(env, STRAIGHT, pose(4.4, -3.0, velocity=(4.0, 0.0)))
    for _ in range(10):
        env.step(np.zeros(8))
    assert env.state[0] < 5.0 - 0.25 + 0.05  # the torso (radius 0.25) stays out of the wall


# ----------------------------------------------------------------------------- the rules by hand


def test_final_sets_and_wrong_ways_by_hand():
    assert completes(0.0, 6.01, STRAIGHT) and not completes(0.0, 6.0, STRAIGHT) and not completes(6.5, 0.0, STRAIGHT)
    assert completes(6.01, 0.0, RIGHT) and not completes(6.0, 0.0, RIGHT) and not completes(-6.5, 0.0, RIGHT)
    assert completes(-6.01, 0.0, LEFT) and not completes(-6.0, 0.0, LEFT) and not completes(0.0, 6.5, LEFT)
    for subtask in range(3):
        assert wrong_way(0.0, -7.01, subtask) and not wrong_way(0.0, -6.99, subtask)
    assert not wrong_way(0.0, 7.5, STRAIGHT) and wrong_way(0.0, 7.5, RIGHT) and wrong_way(0.0, 7.5, LEFT)
    assert not wrong_way(7.5, 0.0, RIGHT) and wrong_way(7.5, 0.0, STRAIGHT) and wrong_way(7.5, 0.0, LEFT)
    assert not wrong_way(-7.5, 0.0, LEFT) and wrong_way(-7.5, 0.0, STRAIGHT) and wrong_way(-7.5, 0.0, RIGHT)
    qpos, qvel = pose(0.0, 0.0)[:NQ], np.zeros(NV)
    assert healthy(qpos, qvel)
    for z in (0.19, 1.01):
        qpos[2] = z
        assert not healthy(qpos, qvel)
    qpos[2] = 0.5
    qvel[5] = np.nan
    assert not healthy(qpos, qvel)
    with pytest.raises(ValueError, match="subtask"):
        completes(0.0, 0.0, 3)


@pytest.mark.parametrize(
    ("subtask", "x", "y", "velocity"),
    [(STRAIGHT, 0.4, 5.9, (0.0, 4.0)), (RIGHT, 5.9, -1.0, (4.0, 0.0)), (LEFT, -5.9, 1.0, (-4.0, 0.0))],
)
def test_a_state_sliding_into_each_final_set_completes(subtask, x, y, velocity):
    env = AntRoomsEnv()
    start(env, subtask, pose(x, y, velocity=velocity))
    _, reward, terminated, truncated, info = env.step(np.zeros(8))
    assert info["subtask_completed"] and not info["crashed"] and not terminated and not truncated
    end = info["completion_observation"]  # the observation is the state: (x, y) first
    assert completes(float(end[0]), float(end[1]), subtask) and reward > 100.0


@pytest.mark.parametrize(
    ("subtask", "x", "y", "velocity"),
    [
        (STRAIGHT, 6.9, 0.5, (4.0, 0.0)),  # out through the right door while going straight
        (RIGHT, -6.9, 0.5, (-4.0, 0.0)),  # out through the left door while going right
        (LEFT, 0.5, 6.9, (0.0, 4.0)),  # out through the top door while going left
        (STRAIGHT, 0.5, -6.9, (0.0, -4.0)),  # back out through the bottom door
    ],
)
def test_a_state_past_a_wrong_wall_crashes(subtask, x, y, velocity):
    env = AntRoomsEnv()
    start(env, subtask, pose(x, y, velocity=velocity))
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert info["crashed"] and terminated and not info["subtask_completed"]


def test_an_ant_thrown_up_is_unhealthy_and_crashes():
    env = AntRoomsEnv()
    state = pose(0.0, 0.0, z=0.9)
    state[NQ + 2] = 6.0  # 6 m/s upward: above 1.0 m within the step
    start(env, STRAIGHT, state)
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert info["crashed"] and terminated and env.state[2] > 1.0


def test_rewards_by_hand():
    # Straight's goal is (0, 7): 0.1 m nearer in 0.05 s is 2 m/s, plus 1 for surviving.
    zeros = np.zeros((13, 6))
    assert progress_reward((0.0, 0.0), (0.0, 0.1), STRAIGHT, np.zeros(8), zeros, True) == pytest.approx(3.0)
    # Half torque on all 8 motors costs 0.5 * 8 * 0.25 = 1; ten unit contact forces 5e-4 * 10.
    forces = zeros.copy()
    forces.flat[:10] = 1.0
    assert progress_reward((0.0, 0.0), (0.0, 0.1), STRAIGHT, np.full(8, 0.5), forces, True) == pytest.approx(1.995)
    # Right's goal (7, 0) from (0, 0) to (0, 1): farther by sqrt(50) - 7; unhealthy: no survive reward.
    expected = (7.0 - math.sqrt(50.0)) / 0.05
    assert progress_reward((0.0, 0.0), (0.0, 1.0), RIGHT, np.zeros(8), zeros, False) == pytest.approx(expected)
    assert progress_reward((-3.0, 0.0), (-3.1, 0.0), LEFT, np.zeros(8), zeros, True) == pytest.approx(3.0)


def test_the_env_s_reward_is_the_rule_on_its_own_states():
    env = AntRoomsEnv()
    env.reset(seed=3, options={"initial_subtask": LEFT})
    rng = np.random.default_rng(0)
    for _ in range(20):
        before = env.state.copy()
        action = rng.uniform(-1.0, 1.0, 8).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        qpos, qvel, forces = split_state(env.state)
        expected = progress_reward(before[:2], qpos[:2], LEFT, action.astype(np.float64), forces, healthy(qpos, qvel))
        assert reward == pytest.approx(expected, rel=1e-12) and not info["subtask_completed"]
        if terminated or truncated:
            break


# ----------------------------------------------------------------------------- jumps


@pytest.mark.parametrize(
    ("subtask", "state", "position", "heading", "velocity"),
    [
        # straight: 12 m down, same heading and velocity.
        (STRAIGHT, pose(0.3, 5.9, 30.0, velocity=(0.5, 4.0)), "y - 12", 30.0, (0.5, 4.0)),
        # left: (x, y) -> (y, -x - 12), turned by -90 degrees, (vx, vy) -> (vy, -vx).
        (LEFT, pose(-5.9, 0.3, 30.0, velocity=(-4.0, 0.5)), "left", -60.0, (0.5, 4.0)),
        # right: (x, y) -> (-y, x - 12), turned by +90 degrees, (vx, vy) -> (-vy, vx).
        (RIGHT, pose(5.9, 0.3, 30.0, velocity=(4.0, 0.5)), "right", 120.0, (-0.5, 4.0)),
    ],
)
def test_the_jump_places_the_ant_where_the_authors_transition_does(subtask, state, position, heading, velocity):
    env = AntRoomsEnv()
    start(env, subtask, state, task=[ANT_ROOMS_SUBTASKS[subtask], "straight"])
    _, _, _, _, info = env.step(np.zeros(8))
    assert info["subtask_completed"] and info["next_subtask"] == STRAIGHT
    end = info["completion_observation"].astype(np.float64)
    x, y = float(end[0]), float(end[1])
    expected_xy = {"y - 12": (x, y - 12.0), "left": (y, -x - 12.0), "right": (-y, x - 12.0)}[position]
    qpos, qvel, _ = split_state(env.state)
    np.testing.assert_allclose(qpos[:2], expected_xy, atol=1e-5)  # the completion observation is float32
    assert yaw(qpos[3:7]) == pytest.approx(heading, abs=0.5)  # the step itself turns the ant a little
    np.testing.assert_allclose(qvel[:2], velocity, atol=0.1)
    # The jump keeps the joints, the height and the body-frame angular velocity.
    np.testing.assert_allclose(qpos[2], end[2], atol=1e-6)
    np.testing.assert_allclose(qpos[7:], end[7:NQ], atol=1e-6)
    np.testing.assert_allclose(qvel[2:], end[NQ + 2 : NQ + NV], atol=1e-5)
    # Every candidate is the same jumped state; the observation returned is the candidate's.
    candidates = info["candidate_observations"]
    assert (candidates == candidates[0]).all()


def test_jump_pose_by_hand_on_exact_numbers():
    qpos = pose(-6.5, 1.0, 0.0)[:NQ]
    qvel = np.arange(NV, dtype=np.float64)
    left_qpos, left_qvel = jump_pose(qpos, qvel, LEFT)
    np.testing.assert_allclose(left_qpos[:3], (1.0, 6.5 - 12.0, 0.75))
    np.testing.assert_allclose(left_qpos[3:7], (math.sqrt(0.5), 0.0, 0.0, -math.sqrt(0.5)))
    np.testing.assert_allclose(left_qvel[:3], (1.0, -0.0, 2.0))
    np.testing.assert_array_equal(left_qvel[3:], qvel[3:])
    right_qpos, right_qvel = jump_pose(pose(6.5, 1.0)[:NQ], qvel, RIGHT)
    np.testing.assert_allclose(right_qpos[:2], (-1.0, 6.5 - 12.0))
    assert yaw(right_qpos[3:7]) == pytest.approx(90.0)
    np.testing.assert_allclose(right_qvel[:2], (-1.0, 0.0))
    # Turning twice by +90 degrees is a half turn: the product composes rotations.
    twice, _ = jump_pose(right_qpos, right_qvel, RIGHT)
    assert abs(yaw(twice[3:7])) == pytest.approx(180.0)
    assert np.linalg.norm(twice[3:7]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="completed"):
        jump_pose(qpos, qvel, 5)


# ----------------------------------------------------------------------------- checkers, seeding, frames


def test_checkers_pass_and_seeding_is_deterministic():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(gym.make(ENV_ID).unwrapped)
        gym_check_env(gym.make(ENV_ID, render_mode="rgb_array").unwrapped, skip_render_check=False)
        # Random torques complete nothing: the completing moves check every subtask's completion.
        assert check_multitask_env(gym.make(ENV_ID), steps=150) == 3
        assert check_multitask_env(gym.make(ENV_ID, observe_position=False), steps=60, seed=2) == 3
    assert [str(w.message) for w in caught if not re.search(UNBOUNDED, str(w.message))] == []
    check_determinism(gym.make(ENV_ID), seed=5, steps=100)
    first, second = AntRoomsEnv(), AntRoomsEnv()
    a, b = first.reset(seed=4)[0], second.reset(seed=4)[0]
    np.testing.assert_array_equal(a["observation"], b["observation"])
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 8))
    for action in actions:
        np.testing.assert_array_equal(first.step(action)[0]["observation"], second.step(action)[0]["observation"])
    assert not np.array_equal(first.reset(seed=5)[0]["observation"], second.reset(seed=4)[0]["observation"])


def test_a_step_is_a_function_of_the_state_and_the_action():
    env = AntRoomsEnv()
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.full(8, 0.3))
    copied = copy.deepcopy(env)
    # A fresh env started from the same state steps alike too (no simulator history is carried).
    fresh = AntRoomsEnv()
    start(fresh, env.current_subtask, env.state[: NQ + NV])
    for action in np.random.default_rng(3).uniform(-1.0, 1.0, (15, 8)):
        expected = env.step(action)[:2]
        for other in (copied, fresh):
            observation, reward = other.step(action)[:2]
            np.testing.assert_array_equal(observation["observation"], expected[0]["observation"])
            assert reward == expected[1]


def test_start_states_are_the_authors_reset():
    env = AntRoomsEnv()
    starts = np.array([env.reset(seed=seed)[0]["observation"][:3] for seed in range(30)])
    assert np.all(np.abs(starts[:, 0]) <= 0.1) and np.all(np.abs(starts[:, 1] + 6.0) <= 0.1)
    assert np.all(np.abs(starts[:, 2] - 0.75) <= 0.1) and starts[:, 0].std() > 0.02
    env.reset(seed=0)
    naive = env.sample_naive_initial_state(RIGHT)
    assert naive.shape == (STATE_SIZE,) and abs(naive[1] + 6.0) <= 0.1


def test_the_observation_is_the_state_with_or_without_the_position():
    env, blind = AntRoomsEnv(), AntRoomsEnv(observe_position=False)
    observation = env.reset(seed=1)[0]["observation"]
    np.testing.assert_array_equal(observation, env.state.astype(np.float32))
    assert blind.reset(seed=1)[0]["observation"].shape == (105,)
    np.testing.assert_array_equal(blind.current_observation()["observation"], observation[2:])


def test_frames_show_the_room_and_the_ant():
    env = AntRoomsEnv(render_mode="rgb_array")
    start(env, RIGHT, pose(2.0, 0.0, 45.0))
    first = env.render()
    assert first.shape == (400, 400, 3) and first.dtype == np.uint8
    colours = {tuple(c) for c in first.reshape(-1, 3)}
    assert {(40, 40, 40), (245, 245, 245), (150, 205, 150), (150, 180, 230), (240, 200, 140), (210, 30, 30)} <= colours
    # The torso is drawn where it is: (2, 0) is right of the frame's centre.
    red = np.argwhere((first == (210, 30, 30)).all(axis=-1))
    assert abs(red[:, 1].mean() - (200 + 2.0 * 400 / 16)) < 3 and abs(red[:, 0].mean() - 200) < 3
    for _ in range(5):
        env.step(np.ones(8))
    assert not np.array_equal(first, env.render())
    small = AntRoomsEnv(render_mode="rgb_array", render_size=64)
    small.reset(seed=0)
    assert small.render().shape == (64, 64, 3)
    legs = env.leg_segments(env.state)
    assert legs.shape == (4, 3, 2)
    # Each leg is 0.28 m to the hip, 0.28 m to the knee and 0.57 m to the foot (Gymnasium's ant.xml), seen from above.
    assert np.all(np.linalg.norm(legs[:, 0] - env.state[:2], axis=-1) <= 0.29)


_MUJOCO_FRAME = """
import numpy as np
from robust_options.envs.ant_rooms import AntRoomsEnv
env = AntRoomsEnv(render_mode="rgb_array", renderer="mujoco", render_size=96)
env.reset(seed=0)
first = env.render()
for _ in range(5):
    env.step(np.ones(8))
later = env.render()
assert first.shape == (96, 96, 3) and first.dtype == np.uint8 and first.std() > 10, (first.shape, first.std())
assert not np.array_equal(first, later)
env.close()
"""


def test_mujoco_s_own_frames_where_opengl_is_there():
    """``renderer="mujoco"`` under ``MUJOCO_GL=egl`` (in a subprocess: MuJoCo reads it when imported)."""
    import os

    environment = {**os.environ, "MUJOCO_GL": "egl"}
    probe = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8)"
    if subprocess.run([sys.executable, "-c", probe], env=environment, capture_output=True, timeout=120).returncode:
        pytest.skip("no EGL context on this machine (the default top-down frames need none)")
    done = subprocess.run(
        [sys.executable, "-c", _MUJOCO_FRAME], env=environment, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("subtask", "state", "message"),
    [
        (STRAIGHT, np.zeros(5), "29 values"),
        (STRAIGHT, np.full(29, np.nan), "finite"),
        (STRAIGHT, pose(0.0, 0.0, z=0.1), "healthy range"),
        (STRAIGHT, pose(6.0, 4.0), "inside a wall"),
        (STRAIGHT, pose(0.0, 6.5), "already completes"),
        (LEFT, pose(7.5, 0.0), "wrong way"),
        (RIGHT, {"qpos": np.zeros(NQ)}, "qvel"),
    ],
)
def test_bad_initial_states(subtask, state, message):
    with pytest.raises(ValueError, match=message):
        start(AntRoomsEnv(), subtask, state)


def test_bad_arguments():
    with pytest.raises(TypeError, match="observe_position"):
        AntRoomsEnv(observe_position="yes")
    with pytest.raises(ValueError, match="render_size"):
        AntRoomsEnv(render_size=4)
    with pytest.raises(ValueError, match="renderer"):
        AntRoomsEnv(renderer="opengl")
    with pytest.raises(ValueError, match="unknown subtask"):
        AntRoomsEnv(initial_subtask="up")
    with pytest.raises(ValueError, match="action"):
        env = AntRoomsEnv()
        env.reset(seed=0)
        env.step(np.zeros(3))
    state = pose(0.0, 0.0)
    state[3:7] = 0.0
    with pytest.raises(ValueError, match="quaternion"):
        start(AntRoomsEnv(), STRAIGHT, state)


# ----------------------------------------------------------------------------- evaluation


class StandStill:
    """SB3's ``predict`` giving zero torques: the ant stays in the bottom door, every subtask times out."""

    def predict(self, observation, deterministic: bool = True):
        return np.zeros((len(np.asarray(observation["subtask"]).reshape(-1)), 8), np.float32), None


def test_the_search_adversaries_run():
    kwargs = dict(length=2, n_episodes=1, seed=0, progress_bar=False, env_kwargs={"subtask_time_limit": 4})
    exhaustive = evaluate(StandStill(), ENV_ID, "exhaustive", **kwargs)
    assert exhaustive.success_rate == 0.0 and exhaustive.search["mean_task_success_rate"] == 0.0
    mcts = evaluate(StandStill(), ENV_ID, "mcts", adversary_kwargs={"n_simulations": 6}, **kwargs)
    assert mcts.success_rate == 0.0


# ----------------------------------------------------------------------------- the authors' code


def test_the_authors_rules_agree_on_states_set_by_hand():
    """Crashes, completions, guards, rewards, jumps, starts and walls against keyshor/rosac's ant_rooms
    (mode.py, transition.py, gym_ant.py, ant.xml), where a checkout is given (``ROSAC_REFERENCE``: the
    folder holding ``hybrid_gym/``); their imports are stubbed."""
    import importlib.util
    import os
    from pathlib import Path

    reference = os.environ.get("ROSAC_REFERENCE")
    if not reference:
        pytest.skip("set ROSAC_REFERENCE to a checkout of keyshor/rosac to compare with the authors' code")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diff_ant_rooms.py"
    spec = importlib.util.spec_from_file_location("diff_ant_rooms", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.compare(Path(reference), states=3000, seed=1, starts=20)
    counts = result["counts"]
    for rule, count in counts.items():
        assert count["mismatches"] == count["explained"], (rule, count, result["examples"][rule])
    assert (
        counts["crash"]["compared"] == 3000 and counts["jump"]["compared"] > 100 and counts["start"]["compared"] == 20
    )
    for rule in ("structure", "walls", "start", "crash", "completion", "reward"):
        assert counts[rule]["mismatches"] == 0, rule
    assert counts["jump"]["mismatches"] > 0  # their left and right jumps: the two typos, each explained

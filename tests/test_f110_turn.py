"""RobustF110Turn-v0: geometry and the jump against hand-computed cases; the same MDP as RobustF110-v0 step by
step; checkers; seeding; rendering; bad input; evaluation with the search adversaries; the authors' rules."""

from __future__ import annotations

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
from robust_options.envs.f110 import F110_TURN_SUBTASKS, SEGMENTS, TURN_MODES, F110Env, F110TurnEnv
from robust_options.envs.f110.dynamics import arc_length, equilibrium_speed
from robust_options.envs.f110.obstacles import jump_state
from robust_options.envs.f110.turn import make_turn_modes
from robust_options.eval import evaluate
from test_f110_env import follow_the_gap

ENV_ID = "RobustF110Turn-v0"
STRAIGHT, SQUARE_RIGHT, SQUARE_LEFT, SHARP_RIGHT, SHARP_LEFT = range(5)
UP = math.pi / 2
SQRT3 = math.sqrt(3.0)
# RobustF110-v0's index of each of our subtasks (straight, right, left, sharp_right, sharp_left there), and
# ours of each of its: the same list, for the map swaps pairs.
F110_INDEX = [[s.name for s in SEGMENTS].index(n) for n in ("straight", "right", "left", "sharp_right", "sharp_left")]


def start(env, subtask, state, **options):
    return env.reset(seed=0, options={"initial_subtask": subtask, "initial_state": state, **options})


class GapFollower:
    """SB3's ``predict`` of the follow-the-gap LiDAR controller; ``blind_to`` steers straight in that subtask."""

    def __init__(self, angles: np.ndarray, blind_to: int | None = None) -> None:
        self.angles, self.blind_to = angles, blind_to

    def predict(self, observation, deterministic: bool = True):
        """One action per row of a batch of Dict observations."""
        ranges = np.asarray(observation["observation"])
        subtasks = np.asarray(observation["subtask"]).reshape(-1)
        actions = [
            np.zeros(1) if int(k) == self.blind_to else follow_the_gap(r, self.angles) for r, k in zip(ranges, subtasks)
        ]
        return np.stack(actions).astype(np.float32), None


# ----------------------------------------------------------------------------- registration and geometry


def test_registered_env_has_the_authors_settings():
    env = gym.make(ENV_ID)
    inner = env.unwrapped
    assert isinstance(inner, F110TurnEnv) and inner.subtasks == F110_TURN_SUBTASKS
    assert inner.subtasks == ("straight", "square_right", "square_left", "sharp_right", "sharp_left")
    assert inner.subtask_time_limit == 50 and inner.max_episode_steps == 500 == env.spec.max_episode_steps
    assert inner.completion_bonus == 100.0 and inner.gamma == 0.99 and inner.num_beams == 1081
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)  # use_throttle=False, as theirs
    assert env.observation_space["observation"] == gym.spaces.Box(0.0, 5.0, (1081,), np.float32)  # no turn
    assert env.observation_space["subtask"] == gym.spaces.Discrete(5)
    assert inner.subtask_functions is None and inner.supports_naive_start
    info, f110 = get_env_info(ENV_ID), get_env_info("RobustF110-v0")
    assert info.short_name == "f110_turn" and info.evaluation_task_length == 25
    assert dict(info.hyperparameters["rosac"]) == dict(f110.hyperparameters["rosac"])
    assert dict(info.hyperparameters["sac"]) == dict(f110.hyperparameters["sac"])  # batch 5 x 128
    assert F110TurnEnv(action="throttle_steering", num_beams=3).action_space.shape == (2,)


def test_geometry_is_the_authors_straight_and_turns():
    w = 0.75
    straight, square_right, square_left, sharp_right, sharp_left = TURN_MODES
    np.testing.assert_array_equal(straight.walls[0], [(-w, -15), (-w, 5)])
    np.testing.assert_array_equal(square_right.walls[0], [(-w, -10), (-w, w), (7, w)])
    np.testing.assert_array_equal(square_left.walls[1], [(w, -10), (w, w), (-7, w)])
    # Sharp right by hand: (2 - sqrt3) 0.75 = 0.2010, (-5 + 1.5) / sqrt3 = -2.0207, -sqrt3 0.75 = -1.2990.
    np.testing.assert_allclose(sharp_right.walls[0], [(-w, -10), (-w, w), (0.200962, w), (5, -2.020726)], atol=1e-6)
    np.testing.assert_allclose(sharp_right.walls[1], [(w, -10), (w, -1.299038), (5, -3.752777)], atol=1e-6)
    np.testing.assert_allclose(sharp_left.walls[1][2:], [(-0.200962, w), (-5, -2.020726)], atol=1e-6)
    assert straight.start == (0.0, -10.0, UP) and all(m.start == (0.0, -6.0, UP) for m in TURN_MODES[1:])
    assert straight.goal == (0.0, 0.0, UP) and square_right.goal == (w, 0.0, 0.0)
    assert square_left.goal == (-w, 0.0, math.pi)
    assert sharp_right.goal == pytest.approx((w, -w / SQRT3, -math.pi / 6))
    assert sharp_left.goal == pytest.approx((-w, -w / SQRT3, math.radians(210)))
    for mode in TURN_MODES:
        assert mode.obstacle == () and mode.unsafe_regions == () and mode.obstacle_box == (-1.0, 1.0, -1.0, 1.0)
        assert mode.start_noise == pytest.approx((0.2, 0.2, math.radians(30))) and mode.start_speed == (2.5, 0.5)
        assert mode.start_transition == mode.start and mode.goal_transition == mode.goal
        assert mode.naive_start_region is None
    # Completion regions.
    assert straight.is_complete(0.7, 0.0) and not straight.is_complete(0.0, -0.01) and not straight.is_complete(0.8, 1)
    assert square_right.is_complete(0.75, 0.7) and not square_right.is_complete(0.74, 0.0)
    assert square_left.is_complete(-3.0, -0.75) and not square_left.is_complete(-3.0, -0.76)
    # Sharp right: x >= 0.75 and (-x - 1.5) / sqrt3 <= y <= (-x + 1.5) / sqrt3.
    assert sharp_right.is_complete(2.0, -0.5 / SQRT3 - 0.01) and not sharp_right.is_complete(2.0, -0.5 / SQRT3 + 0.01)
    assert sharp_right.is_complete(2.0, -3.5 / SQRT3 + 0.01) and not sharp_right.is_complete(2.0, -3.5 / SQRT3 - 0.01)
    assert sharp_left.is_complete(-2.0, -0.5 / SQRT3 - 0.01) and not sharp_left.is_complete(-0.74, -0.5)
    # Other sizes: several straights get their lengths in their names.
    modes = make_turn_modes(straight_lengths=(5.0, 12.5), hall_width=2.0)
    assert [m.name for m in modes] == ["straight_5m", "straight_12.5m", *F110_TURN_SUBTASKS[1:]]
    assert modes[1].start == (0.0, -12.5, UP) and modes[1].walls[0][0].tolist() == [-1.0, -17.5]
    assert modes[2].goal == (1.0, 0.0, 0.0)


def test_the_same_mdp_as_robust_f110_step_by_step():
    """RobustF110-v0's segments were built from the authors' older f110/mode.py; f110_turn's obstacle modes
    have the same walls, goals, regions, starts, dynamics, rewards and jumps: the same steps, bit for bit."""
    rng = np.random.default_rng(0)
    ours, theirs = F110TurnEnv(num_beams=31), F110Env(num_beams=31)
    compared = completions = crashes = 0
    while compared < 400:
        k = int(rng.integers(5))
        segment = F110_INDEX[k]
        # A random state where RobustF110-v0 accepts one: anywhere, or just short of the goal.
        state = (rng.uniform(-2.0, 2.0), rng.uniform(-10.0, 1.0), rng.uniform(0.0, 5.0), rng.uniform(-math.pi, math.pi))
        if rng.random() < 0.5:
            gx, gy, gh = TURN_MODES[k].goal
            back, aside = rng.uniform(0.0, 0.6), rng.uniform(-0.6, 0.6)
            x, y = gx - back * math.cos(gh) - aside * math.sin(gh), gy - back * math.sin(gh) + aside * math.cos(gh)
            state = (x, y, rng.uniform(0.0, 5.0), gh + rng.uniform(-0.8, 0.8))
        try:
            theirs.reset(options={"initial_subtask": segment, "initial_state": state})
        except ValueError:
            continue
        ours.reset(options={"initial_subtask": k, "initial_state": (*state, 0.0, 0.0)})
        action = rng.uniform(-1.0, 1.0, 1).astype(np.float32)
        a = ours.step(action)
        b = theirs.step(action)
        assert a[1] == b[1] and a[2] == b[2] and a[4]["crashed"] == b[4]["crashed"]
        assert a[4]["subtask_completed"] == b[4]["subtask_completed"]
        if a[4]["subtask_completed"]:
            completions += 1
            np.testing.assert_array_equal(a[4]["completion_observation"], b[4]["completion_observation"])
            # Every candidate: the same jump (to the last bit of the 210 deg goal heading) and scan.
            np.testing.assert_allclose(
                a[4]["candidate_observations"][F110_INDEX], b[4]["candidate_observations"], atol=1e-5
            )
        else:  # the end of the step (after a completion, each env's adversary picks its own next subtask)
            np.testing.assert_array_equal(ours.state[:4], theirs.state)
            np.testing.assert_array_equal(a[0]["observation"], b[0]["observation"])
        crashes += a[4]["crashed"]
        compared += 1
    assert completions > 50 and crashes > 10


def test_a_completing_step_and_the_authors_jump_by_hand():
    env = F110TurnEnv(num_beams=11)
    start(env, STRAIGHT, (0.1, -0.1, 2.0, UP, 0.0, 0.0), task=["straight", "square_right"])
    observation, reward, terminated, _, info = env.step([0.0])  # straight on at u = 16, from 2 m/s
    distance = 0.24 + (2.0 - 2.4) * (1.0 - math.exp(-0.1633)) / 1.633
    assert distance == pytest.approx(arc_length(2.0, equilibrium_speed(16.0), 0.1))
    # The L1 distance to the goal point (0, 0) goes from 0.1 + 0.1 to 0.1 + |-0.1 + D|: past the point.
    progress = 0.2 - (0.1 + abs(-0.1 + distance))
    assert info["subtask_completed"] and not terminated and reward == pytest.approx(-3.0 + 10.0 * progress + 100.0)
    # Their F110ObstacleTrans: goal (0, 0) at 90 deg onto square_right's start (0, -6) at 90 deg: y - 6.
    np.testing.assert_allclose(env.state[[0, 1, 3]], (0.1, -0.1 + distance - 6.0, UP), atol=1e-12)
    assert observation["observation"].shape == (11,) and info["candidate_observations"].shape == (5, 11)
    # By hand, with a turn: from square_right's goal (0.75, 0) at 0 deg onto the straight's start (0, -10)
    # at 90 deg, the offset (0.15, 0.2) turns a quarter left: (-0.2, 0.15).
    jumped = jump_state(np.array([0.9, 0.2, 3.0, 0.1, 0, 0, 0]), TURN_MODES[1], TURN_MODES[0], np.random.default_rng(0))
    np.testing.assert_allclose(jumped[[0, 1, 2, 3, 6]], (-0.2, -9.85, 3.0, 0.1 + UP, 0.1 + UP), atol=1e-12)
    assert -1.0 <= jumped[4] <= 1.0 and -1.0 <= jumped[5] <= 1.0  # a centre drawn, as theirs
    # From sharp_left's goal at 210 deg onto square_left's start at 90 deg: a turn of -120 deg.
    gx, gy, _ = TURN_MODES[SHARP_LEFT].goal
    jumped = jump_state(
        np.array([gx - 0.1, gy, 2.0, math.radians(200), 0, 0, 0]),
        TURN_MODES[4],
        TURN_MODES[2],
        np.random.default_rng(0),
    )
    turn = math.radians(-120)
    np.testing.assert_allclose(jumped[:2], (-0.1 * math.cos(turn), -6.0 - 0.1 * math.sin(turn)), atol=1e-12)
    assert jumped[3] == pytest.approx(math.radians(80))


def test_walls_stop_the_car_and_nothing_else_does():
    env = F110TurnEnv(num_beams=3)
    start(env, STRAIGHT, (0.0, -5.0, 2.0, 0.0, 0.0, 0.0))  # across the corridor, towards x = 0.75
    for _ in range(10):
        _, reward, terminated, _, info = env.step([0.0])
        if terminated:
            break
    assert info["crashed"] and reward == -100.0 and env.state[0] == pytest.approx(0.75 - 0.1, abs=1e-9)
    # Back down the straight: no unsafe region, the walls run on to y = -15.
    start(env, STRAIGHT, (0.0, -9.0, 2.0, -UP, 0.7, -0.3))
    for _ in range(10):
        assert not env.step([0.0])[4]["crashed"]


def test_start_states_are_the_authors_distribution():
    env = F110TurnEnv(num_beams=3)
    for seed in range(200):
        env.reset(seed=seed, options={"initial_subtask": seed % 5})
        x, y, speed, heading, obstacle_x, obstacle_y, start_heading = env.state
        assert abs(x) <= 0.2 and abs(y - (-10.0 if seed % 5 == 0 else -6.0)) <= 0.2 and 2.0 <= speed <= 3.0
        assert abs(heading - UP) <= math.radians(30) and start_heading == heading
        assert abs(obstacle_x) <= 1.0 and abs(obstacle_y) <= 1.0
        # The obstacle centre is drawn first: x, y, speed and heading are the 3rd to 6th draws.
        draws = np.random.default_rng(seed)
        draws.uniform(size=2)
        assert x == pytest.approx(draws.uniform(-0.2, 0.2))
    # NAIVE's: the authors' per-mode reset, which no mode overrides: the same distribution.
    env.reset(seed=1)
    naive = np.array([env.sample_naive_initial_state(SHARP_LEFT) for _ in range(100)])
    assert (np.abs(naive[:, 0]) <= 0.2).all() and (np.abs(naive[:, 1] + 6.0) <= 0.2).all()


# ----------------------------------------------------------------------------- checkers, seeding, frames


def test_checkers_pass_without_warnings_and_seeding_is_deterministic():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(gym.make(ENV_ID, num_beams=61).unwrapped)
        gym_check_env(gym.make(ENV_ID, num_beams=61, render_mode="rgb_array").unwrapped, skip_render_check=False)
        sb3_check_env(gym.make(ENV_ID, num_beams=61).unwrapped, warn=True)
        sb3_check_env(gym.make(ENV_ID, num_beams=61, action="throttle_steering", range_noise=0.02).unwrapped, warn=True)
        # No policy: the completing moves check every subtask's completion and jump.
        assert check_multitask_env(gym.make(ENV_ID, num_beams=61), steps=200) >= 5
    assert [str(w.message) for w in caught] == []
    env = gym.make(ENV_ID)
    angles = env.unwrapped.beam_angles
    assert check_multitask_env(env, lambda o: follow_the_gap(o["observation"], angles), steps=300) >= 10
    check_determinism(gym.make(ENV_ID, num_beams=61, range_noise=0.05), seed=3)
    first, second = (F110TurnEnv(num_beams=31) for _ in range(2))
    a, b = first.reset(seed=4)[0], second.reset(seed=4)[0]
    np.testing.assert_array_equal(a["observation"], b["observation"])
    np.testing.assert_array_equal(first.state, second.state)
    assert not np.array_equal(first.reset(seed=5)[0]["observation"], b["observation"])


def test_frames_show_corridor_region_car_and_path():
    env = F110TurnEnv(render_mode="rgb_array", num_beams=61)
    start(env, SHARP_RIGHT, (0.0, -4.0, 2.0, UP, 0.0, 0.0))
    first = env.render()
    assert first.shape == (400, 400, 3) and first.dtype == np.uint8
    colours = {tuple(c) for c in first.reshape(-1, 3)}
    assert {(20, 20, 20), (210, 30, 30), (240, 150, 40), (150, 205, 150), (245, 245, 245), (140, 170, 230)} <= colours
    for _ in range(4):
        env.step([-0.3])
    later = env.render()
    assert not np.array_equal(first, later) and (later == (40, 90, 200)).all(axis=-1).any()  # the path
    assert F110TurnEnv(num_beams=3).render() is None


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("initial_state", "message"),
    [
        ((0.0, -5.0, 2.5), "4, 6 or 7 values"),
        ((0.0, -5.0, 6.0, 1.0), "speed"),
        ((1.0, -5.0, 2.5, 1.0), "outside the drivable area"),
        ((0.7, -5.0, 2.5, 1.0), "within 0.1 m of a wall"),
        ((0.0, 0.5, 2.5, 1.0), "already completes"),
        ((0.0, -5.0, 2.5, 1.0, 1.5, 0.0), "obstacle box"),
    ],
)
def test_bad_initial_states(initial_state, message):
    with pytest.raises(ValueError, match=message):
        start(F110TurnEnv(num_beams=3), STRAIGHT, initial_state)


def test_bad_arguments():
    with pytest.raises(ValueError, match="straight_lengths"):
        make_turn_modes(straight_lengths=())
    with pytest.raises(ValueError, match="straight_lengths"):
        make_turn_modes(straight_lengths=(10.0, -1.0))
    with pytest.raises(ValueError, match="distinct"):
        make_turn_modes(straight_lengths=(10.0, 10.0))
    with pytest.raises(TypeError, match="straight_lengths"):
        make_turn_modes(straight_lengths="long")
    with pytest.raises(ValueError, match="hall_width"):
        make_turn_modes(hall_width=0.0)
    with pytest.raises(ValueError, match="unknown subtask"):
        F110TurnEnv(initial_subtask="right")  # RobustF110-v0's name; here square_right
    with pytest.raises(ValueError, match="action"):
        F110TurnEnv(action="throttle")


# ----------------------------------------------------------------------------- evaluation


def test_the_search_adversaries_find_the_subtask_the_controller_fails():
    kwargs = dict(length=2, n_episodes=1, seed=0, progress_bar=False, env_kwargs={"num_beams": 1081})
    angles = F110TurnEnv(num_beams=1081).beam_angles
    robust = evaluate(GapFollower(angles), ENV_ID, "exhaustive", **kwargs)
    assert robust.success_rate == 1.0 and robust.search["mean_task_success_rate"] == 1.0
    flawed = evaluate(GapFollower(angles, blind_to=SHARP_LEFT), ENV_ID, "exhaustive", **kwargs)
    assert flawed.success_rate == 0.0 and "sharp_left" in flawed.worst_task
    assert flawed.search["mean_task_success_rate"] == pytest.approx(16 / 25)  # the tasks without sharp_left
    mcts = evaluate(
        GapFollower(angles, blind_to=SHARP_LEFT), ENV_ID, "mcts", adversary_kwargs={"n_simulations": 40}, **kwargs
    )
    assert mcts.success_rate == 0.0 and "sharp_left" in mcts.worst_task


# ----------------------------------------------------------------------------- the authors' code


def test_the_authors_rules_agree_step_by_step():
    """Steps, rewards, crashes, completions, observations, starts and jumps against keyshor/rosac's
    obstacle_mode.py, f110_turn/mode.py and f110/transition.py, where a checkout is given
    (``ROSAC_REFERENCE``: the folder holding ``hybrid_gym/``); their imports are stubbed."""
    import importlib.util
    import os
    from pathlib import Path

    reference = os.environ.get("ROSAC_REFERENCE")
    if not reference:
        pytest.skip("set ROSAC_REFERENCE to a checkout of keyshor/rosac to compare with the authors' code")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diff_f110_turn.py"
    spec = importlib.util.spec_from_file_location("diff_f110_turn", script)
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

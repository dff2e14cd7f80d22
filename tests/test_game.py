"""The stagewise zero-sum game G (PettingZoo AEC): PettingZoo's own checkers, and the game's semantics
checked against the single-agent multi-task env it wraps."""

from __future__ import annotations

import functools
import importlib
import itertools
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo import AECEnv
from pettingzoo.test import api_test, parallel_api_test, render_test, seed_test
from pettingzoo.utils.conversions import aec_to_parallel

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs import ENV_IDS
from robust_options.envs.core import ExternalAdversary, MultiTaskEnv, RandomAdversary
from robust_options.envs.game import (
    ADVERSARY,
    OPTIONS,
    StagewiseGame,
    candidate_observation_space,
    parallel_env,
    raw_env,
)
from robust_options.envs.game import env as game_env

# PettingZoo's recommendations that this game departs from on purpose: the issue names the agents
# "options" and "adversary", and the two agents' spaces differ by nature.
pytestmark = [
    pytest.mark.filterwarnings("ignore:We recommend agents to be named:UserWarning"),
    pytest.mark.filterwarnings("ignore:The class of .* spaces is different between two agents:UserWarning"),
    pytest.mark.filterwarnings("ignore:Agents have different .* space sizes:UserWarning"),
    pytest.mark.filterwarnings("ignore:Observations are different shapes:UserWarning"),
    # api_test resets with options={"options": 1}, which the game ignores with a warning.
    pytest.mark.filterwarnings("ignore:StagewiseGame.reset. options \\['options'\\] are ignored:UserWarning"),
]

ROOMS = "RobustRooms-v0"


def _importable(env_id: str) -> str:
    """Skip the test if the env id's entry-point module cannot be imported (yet)."""
    module = ENV_IDS[env_id].split(":")[0]
    try:
        importlib.import_module(module)
    except ImportError as error:
        pytest.skip(f"{env_id}: module {module} cannot be imported yet ({error})")
    return env_id


@pytest.fixture(params=sorted(ENV_IDS))
def env_id(request) -> str:
    return _importable(request.param)


# ----------------------------------------------------------------------------- a test double
class ChainEnv(MultiTaskEnv[int]):
    """A tiny multi-task env: a counter that completes its subtask after ``length`` advances.

    Action 0 stays, 1 advances. A subtask may not follow itself (so the adversary's mask has
    zeros), and the jump depends on the next subtask (position = next % 2 where length > 1), so the candidate
    observations differ. The start position is drawn from ``np_random``. No crashes; episodes are
    truncated by ``max_episode_steps``.
    """

    def __init__(self, *, observation_kind: str = "box", length: int = 3, max_episode_steps: int = 40) -> None:
        k = 3
        self.length = length
        self.kind = observation_kind
        if observation_kind == "box":
            inner = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        elif observation_kind == "discrete":
            inner = spaces.Discrete((length + 1) * k)
        elif observation_kind == "multidiscrete":
            inner = spaces.MultiDiscrete([length + 1, k], start=[1, 1])
        else:
            raise ValueError(f"unknown observation_kind {observation_kind!r}")
        super().__init__(
            observation_space=inner,
            action_space=spaces.Discrete(2),
            subtasks=("a", "b", "c"),
            completion_bonus=1.0,
            gamma=0.9,
            subtask_time_limit=12,
            max_episode_steps=max_episode_steps,
            successors=~np.eye(k, dtype=bool),
        )

    def _sample_initial_state(self, subtask: int) -> int:
        return int(self.np_random.integers(min(2, self.length)))

    def _check_initial_state(self, state: Any, subtask: int) -> int:
        if not isinstance(state, int) or not 0 <= state < self.length:
            raise ValueError(f"initial_state must be an int in [0, {self.length}), got {state!r}")
        return state

    def _transition(self, state: int, action: Any, subtask: int) -> tuple[int, float, bool]:
        return state + int(action), -0.1 * (subtask + 1) - 0.01 * state, False

    def _is_complete(self, state: int, subtask: int) -> bool:
        return state >= self.length

    def _jump(self, state: int, completed: int, next_subtask: int) -> int:
        return next_subtask % min(2, self.length)  # never a final state (the paper's assumption)

    def _observe(self, state: int, subtask: int) -> Any:
        if self.kind == "box":
            return np.array([(state + 1) / (self.length + 1), (subtask + 1) / 3], dtype=np.float32)
        if self.kind == "discrete":
            return np.int64(state + (self.length + 1) * subtask)
        return np.array([state + 1, subtask + 1], dtype=np.int64)


def chain_game(observation_mode: str = "dict", **kwargs) -> AECEnv:
    return game_env(ChainEnv(**kwargs), observation_mode=observation_mode)


# ----------------------------------------------------------------------------- a Rooms controller
def _towards(position: np.ndarray, target: tuple[float, float]) -> np.ndarray:
    dx, dy = target[0] - position[0], target[1] - position[1]
    speed = min(1.0, math.hypot(dx, dy))
    heading = math.atan2(dy, dx)
    if math.cos(heading) < 0:  # headings cover [-pi/2, pi/2] only: move backwards
        speed, heading = -speed, heading - math.copysign(math.pi, heading)
    return np.array([speed, heading / (math.pi / 2)], dtype=np.float32)


def rooms_controller(observation: dict) -> np.ndarray:
    """Completes any Rooms subtask, leaving each room where the next one starts right of the bar."""
    position = np.asarray(observation["observation"], dtype=np.float64) * 6.0
    via, exit_point = {0: ((0.5, 0.5), (-5.5, 0.5)), 1: ((0.5, -0.5), (5.5, -0.5)), 2: ((0.5, 0.0), (0.5, 5.5))}[
        int(observation["subtask"])
    ]
    return _towards(position, via if position[1] < via[1] - 1e-3 else exit_point)


def random_policy(space: spaces.Space, seed: int):
    """Seeded uniform actions from ``space`` (ignoring the observation)."""
    space.seed(seed)
    return lambda observation: space.sample()


def advance(observation) -> int:
    """ChainEnv's options policy that always advances."""
    return 1


def random_adversary(seed: int):
    rng = np.random.default_rng(seed)
    return lambda observation: int(rng.choice(np.flatnonzero(observation["action_mask"])))


def play(game: AECEnv, options_policy, adversary_policy, *, seed: int, options: dict | None = None) -> list[dict]:
    """Play one game to its end; per step, record the agent, what it saw and did, and the rewards and infos after."""
    game.reset(seed=seed, options=options)
    log = []
    for agent in game.agent_iter():
        observation, _, terminated, truncated, _ = game.last()
        if terminated or truncated:
            action = None
        elif agent == OPTIONS:
            action = options_policy(observation)
        else:
            action = adversary_policy(observation)
        game.step(action)
        log.append(
            {
                "agent": agent,
                "observation": observation,
                "terminated": terminated,
                "truncated": truncated,
                "action": action,
                "rewards": dict(game.rewards),
                "infos": {a: dict(i) for a, i in game.infos.items()},
            }
        )
    return log


def random_task(env: MultiTaskEnv, length: int, seed: int) -> list[int]:
    """A random task of ``length`` subtasks that respects the env's successor constraints."""
    rng = np.random.default_rng(seed)
    task = [int(rng.integers(env.num_subtasks))]
    while len(task) < length:
        task.append(int(rng.choice(np.flatnonzero(env.successors[task[-1]]))))
    return task


# ----------------------------------------------------------------------------- PettingZoo checkers
def test_api_test_passes(env_id):
    api_test(game_env(env_id), num_cycles=1000)


@pytest.mark.parametrize("kind", ["box", "discrete", "multidiscrete"])
def test_api_test_passes_on_a_game_where_the_adversary_moves(kind):
    api_test(chain_game(observation_kind=kind), num_cycles=1000)


def test_seed_test_passes(env_id):
    seed_test(functools.partial(game_env, env_id), num_cycles=500)


def test_seed_test_passes_on_a_game_where_the_adversary_moves():
    seed_test(chain_game, num_cycles=500)


def test_render_test_passes(env_id):
    import matplotlib

    matplotlib.use("Agg")  # human mode draws with matplotlib; no display in the test run
    render_test(functools.partial(game_env, env_id))


def test_parallel_api_test_passes_on_the_turn_based_conversion(env_id):
    parallel_api_test(parallel_env(env_id), num_cycles=1000)


def test_parallel_api_test_passes_on_a_game_where_the_adversary_moves():
    parallel_api_test(parallel_env(ChainEnv()), num_cycles=1000)


def test_plain_aec_to_parallel_is_refused():
    with pytest.raises(AssertionError, match="is_parallelizable"):
        aec_to_parallel(game_env(ROOMS))


def test_turn_based_parallel_env_steps_the_active_agent_only():
    par = parallel_env(ChainEnv(length=1))
    observations, _ = par.reset(seed=3)
    assert set(observations) == {OPTIONS, ADVERSARY}
    # length 1: one advance completes the subtask, so the adversary is active next.
    _, rewards, _, _, infos = par.step({OPTIONS: 1, ADVERSARY: 0})
    assert infos[OPTIONS]["active_agent"] == ADVERSARY
    assert rewards[OPTIONS] == -rewards[ADVERSARY] != 0
    game = par.unwrapped
    completed = game.observe(ADVERSARY)["completed_subtask"]
    legal = next(k for k in range(3) if k != completed)
    _, rewards, _, _, infos = par.step({OPTIONS: 1, ADVERSARY: legal})  # the options' action is ignored
    assert infos[ADVERSARY]["active_agent"] == OPTIONS
    assert rewards == {OPTIONS: 0.0, ADVERSARY: 0.0}
    assert game.observe(OPTIONS)["subtask"] == legal


# ----------------------------------------------------------------------------- structure
def test_agents_and_spaces():
    game = raw_env(ROOMS)
    inner = game.multitask_env
    assert game.possible_agents == [OPTIONS, ADVERSARY] and game.max_num_agents == 2
    game.reset(seed=0)
    assert game.agents == [OPTIONS, ADVERSARY] and game.num_agents == 2 and game.agent_selection == OPTIONS
    assert game.observation_space(OPTIONS) is inner.observation_space
    assert game.action_space(OPTIONS) == inner.action_space
    assert game.action_space(ADVERSARY) == spaces.Discrete(3)
    adversary_space = game.observation_space(ADVERSARY)
    assert set(adversary_space) == {"completed_subtask", "candidate_observations", "action_mask"}
    assert adversary_space["completed_subtask"] == spaces.Discrete(3)
    candidates = adversary_space["candidate_observations"]
    inner_space = inner.observation_space["observation"]
    assert isinstance(candidates, spaces.Box) and candidates.shape == (3, *inner_space.shape)
    assert candidates.dtype == inner_space.dtype
    np.testing.assert_array_equal(candidates.low, np.broadcast_to(inner_space.low, (3, 2)))
    assert adversary_space["action_mask"] == spaces.Box(0, 1, shape=(3,), dtype=np.int8)
    for agent in game.possible_agents:
        assert game.observation_space(agent) is game.observation_space(agent)
        assert game.action_space(agent) is game.action_space(agent)
    with pytest.raises(ValueError, match="agent must be one of"):
        game.observation_space("player_0")


def test_candidate_spaces_match_the_inner_observation_space():
    box = candidate_observation_space(spaces.Box(-1.0, np.array([1.0, 2.0], dtype=np.float32), dtype=np.float32), 4)
    assert box.shape == (4, 2) and box.dtype == np.float32 and box.high[3, 1] == 2.0
    discrete = candidate_observation_space(spaces.Discrete(5, start=2), 3)
    assert discrete == spaces.MultiDiscrete([5, 5, 5], start=[2, 2, 2])
    multi = candidate_observation_space(spaces.MultiDiscrete([2, 7]), 3)
    assert multi.shape == (3, 2) and multi.nvec[2, 1] == 7
    assert candidate_observation_space(spaces.MultiBinary(4), 2).shape == (2, 4)
    with pytest.raises(TypeError, match="inner observation space"):
        candidate_observation_space(spaces.Tuple([spaces.Discrete(2)]), 2)


def test_env_id_kwargs_and_instances_are_accepted():
    game = raw_env(ROOMS, subtask_time_limit=7, initial_subtask="up")
    assert game.multitask_env.subtask_time_limit == 7 and game.subtasks == ("left", "right", "up")
    game.reset(seed=0)
    assert game.observe(OPTIONS)["subtask"] == 2
    instance = gym.make(ROOMS, render_mode="rgb_array")
    game = StagewiseGame(instance)
    assert game.env is instance and game.render_mode == "rgb_array"
    assert isinstance(instance.unwrapped.adversary, ExternalAdversary)


def test_bad_construction_raises():
    with pytest.raises(TypeError, match="multi-task contract"):
        StagewiseGame(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match="only accepted with an env id"):
        StagewiseGame(gym.make(ROOMS), subtask_time_limit=3)
    with pytest.raises(ValueError, match="render_mode"):
        StagewiseGame(gym.make(ROOMS), render_mode="rgb_array")
    with pytest.raises(TypeError, match=r"gymnasium\.Env or an env id"):
        StagewiseGame(42)
    with pytest.raises(ValueError, match="change observations"):
        StagewiseGame(gym.wrappers.TransformObservation(gym.make(ROOMS), lambda o: o, spaces.Dict({})))


def test_calls_before_reset_raise():
    game = raw_env(ROOMS)
    with pytest.raises(RuntimeError, match="reset"):
        game.step(np.zeros(2))
    with pytest.raises(RuntimeError, match="reset"):
        game.observe(OPTIONS)


# ----------------------------------------------------------------------------- reset options
def test_reset_forwards_initial_state_subtask_and_task_length():
    game = raw_env(ROOMS)
    game.reset(seed=0, options={"initial_state": (0.25, -4.0), "initial_subtask": "right", "max_subtasks": 1})
    observation = game.observe(OPTIONS)
    np.testing.assert_allclose(observation["observation"], np.array([0.25, -4.0]) / 6, rtol=1e-6)
    assert observation["subtask"] == 1
    log = play(
        game, rooms_controller, random_adversary(0), seed=0, options={"initial_subtask": "right", "max_subtasks": 1}
    )
    # One completion ends the task: the adversary never moves, both agents end terminated.
    assert [entry["agent"] for entry in log if entry["action"] is not None] == [OPTIONS] * (len(log) - 2)
    assert log[-3]["infos"][OPTIONS]["is_success"] is True
    assert log[-2]["terminated"] and log[-1]["terminated"]


def test_reset_rejects_a_task_and_warns_on_unknown_options():
    game = raw_env(ROOMS)
    with pytest.raises(ValueError, match="'task' is not accepted"):
        game.reset(options={"task": ["up", "left"]})
    with pytest.raises(TypeError, match="options must be a dict"):
        game.reset(options=[("initial_subtask", 0)])
    with pytest.warns(UserWarning, match=r"options \['initial_sate'\] are ignored"):
        game.reset(seed=0, options={"initial_sate": (0.5, -4.0)})


def test_seeding_makes_games_reproducible_and_seeds_differ():
    def start(seed):
        game = raw_env(ROOMS)
        game.reset(seed=seed)
        return game.observe(OPTIONS)

    assert data_equivalence(start(5), start(5))
    assert not np.array_equal(start(5)["observation"], start(6)["observation"])
    logs = [play(raw_env(ROOMS), rooms_controller, random_adversary(1), seed=9) for _ in range(2)]
    assert data_equivalence(logs[0], logs[1])


# ----------------------------------------------------------------------------- the game's semantics
def _lockstep(single: gym.Env, game: StagewiseGame, task: list[int], policy, seed: int, compare_frames: bool):
    """Play the single-agent env under ``task`` and the game with the adversary copying ``task``,
    step for step; assert they agree. Return the number of completions and of adversary moves."""
    observation, _ = single.reset(seed=seed, options={"task": task})
    game.reset(seed=seed, options={"initial_subtask": task[0], "max_subtasks": len(task)})
    position = completions = moves = 0
    shared_keys = (
        "subtask_completed",
        "crashed",
        "subtasks_completed",
        "is_success",
        "completed_subtask",
        "allowed_next_subtasks",
        "candidate_observations",
        "completion_observation",
    )
    while True:
        assert game.agent_selection == OPTIONS
        game_observation, *_ = game.last()
        assert data_equivalence(game_observation, observation)
        if compare_frames:
            np.testing.assert_array_equal(game.render(), single.render())
        action = policy(observation)
        observation, reward, terminated, truncated, info = single.step(action)
        game.step(action)
        assert game.rewards == {OPTIONS: reward, ADVERSARY: -reward}
        game_info = game.infos[OPTIONS]
        for key in shared_keys:
            assert (key in game_info) == (key in info), key
            if key in info:
                assert data_equivalence(game_info[key], info[key]), key
        assert game_info["discount"] == single.unwrapped.gamma
        completions += info["subtask_completed"]
        if terminated or truncated:
            assert game.terminations == {OPTIONS: terminated, ADVERSARY: terminated}
            assert game.truncations == {OPTIONS: truncated, ADVERSARY: truncated}
            if info["subtask_completed"] and info["next_subtask"] is not None:
                # Truncated at a completion: the game ends before the adversary's move.
                assert data_equivalence(
                    game_info["candidate_observations"][info["next_subtask"]], observation["observation"]
                )
            else:
                assert data_equivalence(game.observe(OPTIONS), observation)
            return completions, moves
        if info["subtask_completed"]:
            assert game.agent_selection == ADVERSARY
            assert data_equivalence(game.observe(OPTIONS)["observation"], info["completion_observation"])
            position += 1
            game.step(task[position])
            moves += 1
            assert game.rewards == {OPTIONS: 0.0, ADVERSARY: 0.0}
            assert game.infos[OPTIONS]["next_subtask"] == info["next_subtask"] == task[position]
        else:
            assert game.agent_selection == OPTIONS


@pytest.mark.parametrize("seed", [0, 1])
def test_game_reproduces_the_single_agent_env_under_a_fixed_task_in_rooms(seed):
    single = gym.make(ROOMS, render_mode="rgb_array")
    game = raw_env(ROOMS, render_mode="rgb_array")
    task = random_task(single.unwrapped, 5, seed)
    completions, moves = _lockstep(single, game, task, rooms_controller, seed, compare_frames=True)
    assert completions == 5 and moves == 4  # the controller completes the whole task


def test_game_reproduces_the_single_agent_env_under_a_fixed_task(env_id):
    single = gym.make(env_id)
    game = raw_env(env_id)
    task = random_task(single.unwrapped, 3, seed=2)
    for seed in range(3):
        space = single.action_space
        _lockstep(single, game, task, random_policy(space, seed), seed, compare_frames=False)


def test_game_reproduces_the_single_agent_env_where_the_adversary_moves():
    single, game = ChainEnv(), StagewiseGame(ChainEnv())
    completions, moves = _lockstep(single, game, [0, 2, 1, 0, 1], advance, 4, compare_frames=False)
    assert completions == 5 and moves == 4


def test_truncation_at_a_completion_ends_the_game_without_the_adversary_move():
    task = [0, 1, 2, 0]
    probe = gym.make(ROOMS)
    observation, _ = probe.reset(seed=0, options={"task": task})
    completing_steps, step, done = [], 0, False
    while not done:
        observation, _, terminated, truncated, info = probe.step(rooms_controller(observation))
        step, done = step + 1, terminated or truncated
        if info["subtask_completed"]:
            completing_steps.append(step)
    cap = completing_steps[1]  # the episode step cap falls on the second completion
    single = gym.make(ROOMS, max_episode_steps=cap)
    game = raw_env(ROOMS, max_episode_steps=cap)
    _lockstep(single, game, task, rooms_controller, seed=0, compare_frames=False)
    assert game.truncations == {OPTIONS: True, ADVERSARY: True}
    info = game.infos[OPTIONS]
    assert info["subtask_completed"] and info["awaiting_adversary"] and info["subtasks_completed"] == 2
    assert game.agent_selection == OPTIONS and game.observe(ADVERSARY)["action_mask"].sum() == 0


GAMES = {
    "rooms": (lambda: raw_env(ROOMS), rooms_controller),
    "chain": (lambda: StagewiseGame(ChainEnv()), advance),
}


@pytest.mark.parametrize("name", sorted(GAMES))
def test_rewards_are_zero_sum_and_the_adversary_move_earns_nothing(name):
    make, policy = GAMES[name]
    game = make()
    log = play(game, policy, random_adversary(3), seed=3)
    live = [entry for entry in log if entry["action"] is not None]
    assert sum(entry["agent"] == ADVERSARY for entry in live) >= 3
    for entry in live:
        assert entry["rewards"][OPTIONS] + entry["rewards"][ADVERSARY] == 0.0
        discount = 1.0 if entry["agent"] == ADVERSARY else game.gamma
        assert entry["infos"][OPTIONS]["discount"] == entry["infos"][ADVERSARY]["discount"] == discount
        if entry["agent"] == ADVERSARY:
            assert entry["rewards"] == {OPTIONS: 0.0, ADVERSARY: 0.0}
        else:
            assert entry["rewards"][OPTIONS] != 0.0


def test_discount_is_gamma_after_options_steps_and_one_after_adversary_moves_and_reset():
    game = StagewiseGame(ChainEnv(length=1))
    game.reset(seed=0)
    assert game.infos[OPTIONS]["discount"] == game.infos[ADVERSARY]["discount"] == 1.0
    game.step(0)
    assert game.infos[OPTIONS]["discount"] == game.infos[ADVERSARY]["discount"] == 0.9
    game.step(1)  # completes: the adversary moves next
    assert game.agent_selection == ADVERSARY
    game.step(int(np.flatnonzero(game.observe(ADVERSARY)["action_mask"])[0]))
    assert game.infos[OPTIONS]["discount"] == game.infos[ADVERSARY]["discount"] == 1.0


@pytest.mark.parametrize("name", sorted(GAMES))
def test_adversary_acts_exactly_at_completions(name):
    make, policy = GAMES[name]
    game = make()
    log = play(game, policy, random_adversary(5), seed=5)
    live = [entry for entry in log if entry["action"] is not None]
    moves = 0
    for before, after in itertools.pairwise(live):
        if before["agent"] == OPTIONS:
            info = before["infos"][OPTIONS]
            # The adversary is next exactly when the options' step completed a subtask.
            assert (after["agent"] == ADVERSARY) == info["subtask_completed"]
            if info["subtask_completed"]:
                observation = after["observation"]
                assert observation["completed_subtask"] == info["completed_subtask"]
                np.testing.assert_array_equal(observation["action_mask"], info["allowed_next_subtasks"])
                np.testing.assert_array_equal(observation["candidate_observations"], info["candidate_observations"])
        else:
            moves += 1
            assert after["agent"] == OPTIONS  # the adversary moves once, then the options
            assert after["observation"]["subtask"] == before["action"]
    assert moves >= 3


def test_the_adversary_sees_a_blank_observation_outside_its_turn():
    game = StagewiseGame(ChainEnv(length=2))
    game.reset(seed=0, options={"initial_state": 0})
    space = game.observation_space(ADVERSARY)
    for _ in range(2):
        blank = game.observe(ADVERSARY)
        assert blank["completed_subtask"] == 0 and not blank["action_mask"].any()
        assert not blank["candidate_observations"].any() and space.contains(blank)
        game.step(1)
    turn = game.observe(ADVERSARY)
    assert game.agent_selection == ADVERSARY and turn["action_mask"].sum() == 2 and space.contains(turn)
    game.step(int(np.flatnonzero(turn["action_mask"])[0]))
    assert not game.observe(ADVERSARY)["action_mask"].any()


def test_last_reports_rewards_accumulated_since_the_agents_previous_turn():
    single = ChainEnv()
    task = [1, 0, 2, 0, 1, 2]
    single.reset(seed=8, options={"task": task})
    env_rewards, completes = [], []
    while True:
        _, reward, terminated, truncated, info = single.step(1 if len(env_rewards) % 3 else 0)
        env_rewards.append(reward)
        completes.append(info["subtask_completed"])
        if terminated or truncated:
            break
    game = StagewiseGame(ChainEnv())
    game.reset(seed=8, options={"initial_subtask": task[0], "max_subtasks": len(task)})
    step = position = 0
    since_adversary = 0.0
    while game.agents:
        agent = game.agent_selection
        _, reward, terminated, truncated, _ = game.last()
        if agent == OPTIONS:
            # The options' reward is that of their own previous step (the adversary's move adds 0).
            assert reward == (env_rewards[step - 1] if step else 0.0)
        else:
            assert reward == since_adversary  # minus the options' rewards since the adversary's last turn
            since_adversary = 0.0
        if terminated or truncated:
            game.step(None)
            continue
        if agent == OPTIONS:
            game.step(1 if step % 3 else 0)
            since_adversary -= env_rewards[step]
            step += 1
        else:
            position += 1
            game.step(task[position])
    assert step == len(env_rewards) and position == sum(completes) - 1


def test_illegal_adversary_actions_raise_and_leave_the_game_unchanged():
    game = StagewiseGame(ChainEnv(length=1))
    game.reset(seed=0)
    game.step(1)
    assert game.agent_selection == ADVERSARY
    completed = int(game.observe(ADVERSARY)["completed_subtask"])
    with pytest.raises(ValueError, match="is masked: it may not follow"):
        game.step(completed)  # a subtask may not follow itself in ChainEnv
    with pytest.raises(ValueError, match="out of range"):
        game.step(3)
    with pytest.raises(TypeError, match="integer subtask index"):
        game.step(1.0)
    with pytest.raises(ValueError, match="None"):
        game.step(None)
    assert game.agent_selection == ADVERSARY and game.multitask_env.awaiting_adversary
    legal = (completed + 1) % 3
    game.step(np.int32(legal))
    assert game.agent_selection == OPTIONS and game.observe(OPTIONS)["subtask"] == legal


def test_a_crash_terminates_the_game_for_both_agents_with_dead_steps():
    game = game_env(ROOMS)
    game.reset(seed=0, options={"initial_state": (0.5, -4.0), "initial_subtask": "up"})
    game.step(np.array([-1.0, 0.0]))  # westwards through the obstacle's vertical bar
    assert game.terminations == {OPTIONS: True, ADVERSARY: True}
    assert game.truncations == {OPTIONS: False, ADVERSARY: False}
    _, reward, terminated, _, info = game.last()
    assert game.agent_selection == OPTIONS and terminated and info["crashed"] and reward < -25
    with pytest.raises(ValueError, match="only valid action is None"):
        game.step(np.zeros(2))
    game.step(None)
    assert game.agents == [ADVERSARY] and game.agent_selection == ADVERSARY
    _, adversary_reward, terminated, _, _ = game.last()
    assert terminated and adversary_reward == -reward
    game.step(None)
    assert game.agents == [] and game.rewards == {} and game.infos == {}


def test_a_time_limit_truncates_the_game_for_both_agents():
    game = raw_env(ROOMS, subtask_time_limit=3)
    log = play(game, lambda observation: np.zeros(2, dtype=np.float32), random_adversary(0), seed=0)
    assert [entry["agent"] for entry in log] == [OPTIONS] * 4 + [ADVERSARY]
    assert [entry["action"] is None for entry in log] == [False] * 3 + [True] * 2
    assert log[-2]["truncated"] and log[-1]["truncated"] and not log[-1]["terminated"]
    assert game.agents == []
    with pytest.raises(RuntimeError, match="game is over"):
        game.step(None)


def test_max_episode_steps_caps_the_game_and_pettingzoo_s_max_cycles_is_refused_naming_it():
    game = raw_env(ROOMS, max_episode_steps=4)
    log = play(game, lambda observation: np.zeros(2, dtype=np.float32), random_adversary(0), seed=0)
    assert [entry["agent"] for entry in log] == [OPTIONS] * 5 + [ADVERSARY]
    assert log[-2]["truncated"] and log[-1]["truncated"] and not log[-1]["terminated"]
    with pytest.raises(TypeError, match=r"max_cycles: the game's turns are not cycles.*max_episode_steps"):
        raw_env(ROOMS, max_cycles=4)


def test_adversary_installed_elsewhere_is_replaced_at_reset():
    game = raw_env(ROOMS)
    game.multitask_env.set_adversary(RandomAdversary())
    game.reset(seed=0)
    assert isinstance(game.multitask_env.adversary, ExternalAdversary)


def test_render_delegates_to_the_wrapped_env():
    game = raw_env(ROOMS, render_mode="rgb_array")
    game.reset(seed=0)
    frame = game.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
    np.testing.assert_array_equal(frame, game.env.render())
    assert game.metadata["render_modes"] == ["rgb_array", "human"]
    game.close()


# ----------------------------------------------------------------------------- flat observations, state
def test_api_test_passes_in_flat_mode(env_id):
    api_test(game_env(env_id, observation_mode="flat"), num_cycles=500)


@pytest.mark.parametrize("kind", ["box", "discrete", "multidiscrete"])
def test_flat_mode_passes_pettingzoo_checks_where_the_adversary_moves(kind):
    api_test(chain_game(observation_kind=kind, observation_mode="flat"), num_cycles=1000)
    parallel_api_test(parallel_env(ChainEnv(observation_kind=kind), observation_mode="flat"), num_cycles=1000)
    seed_test(functools.partial(chain_game, observation_kind=kind, observation_mode="flat"), num_cycles=300)


def test_parallel_api_test_passes_in_flat_mode(env_id):
    parallel_api_test(parallel_env(env_id, observation_mode="flat"), num_cycles=500)


def test_flat_spaces_are_gymnasiums_flattening_of_the_dict_spaces():
    flat, nested = raw_env(ROOMS, observation_mode="flat"), raw_env(ROOMS)
    for agent in flat.possible_agents:
        assert flat.observation_space(agent) == spaces.flatten_space(nested.observation_space(agent))
        assert flat.action_space(agent) == nested.action_space(agent)
    # The options' flat view is exactly FlattenObservation's on the single-agent env (one policy serves both).
    single = gym.wrappers.FlattenObservation(gym.make(ROOMS))
    assert flat.observation_space(OPTIONS) == single.observation_space
    # Rooms: 2 coordinates + 3 one-hot subtasks; adversary: 3 mask + 3 x 2 candidates + 3 one-hot.
    assert flat.observation_space(OPTIONS).shape == (5,)
    assert flat.observation_space(ADVERSARY).shape == (12,)
    assert flat.state_space.shape == (17,) and nested.state_space == flat.state_space
    with pytest.raises(ValueError, match="observation_mode must be one of"):
        raw_env(ROOMS, observation_mode="flattened")


def test_flat_game_plays_the_dict_game_flattened_with_the_mask_in_infos():
    """Same seed, same moves: every flat observation is the flattened Dict one; the info mask is the Dict mask."""
    nested_log = play(chain_game(), advance, random_adversary(4), seed=11)
    flat_game = chain_game(observation_mode="flat")
    dict_spaces = raw_env(ChainEnv()).observation_spaces
    rng = np.random.default_rng(4)
    flat_game.reset(seed=11)
    moves = 0
    for agent, entry in zip(flat_game.agent_iter(), nested_log):
        assert agent == entry["agent"]
        observation, _, terminated, truncated, info = flat_game.last()
        assert flat_game.observation_space(agent).contains(observation)
        np.testing.assert_array_equal(observation, spaces.flatten(dict_spaces[agent], entry["observation"]))
        if agent == ADVERSARY:
            np.testing.assert_array_equal(info["action_mask"], entry["observation"]["action_mask"])
        if terminated or truncated:
            action = None
        elif agent == OPTIONS:
            action = 1
        else:
            action = int(rng.choice(np.flatnonzero(info["action_mask"])))
            assert action == entry["action"]
            moves += 1
        flat_game.step(action)
        assert flat_game.rewards == entry["rewards"]
    assert moves > 0
    # Outside the adversary's turn its info mask is all zero (no legal move now).
    flat_game.reset(seed=0)
    assert flat_game.infos[ADVERSARY]["action_mask"].tolist() == [0, 0, 0]


@pytest.mark.parametrize("env_id", [ROOMS, "RobustGridRooms-v0"])
def test_classic_mode_passes_pettingzoo_s_tests(env_id):
    api_test(game_env(env_id, observation_mode="classic"), num_cycles=500)
    parallel_api_test(parallel_env(env_id, observation_mode="classic"), num_cycles=500)
    with pytest.raises(ValueError, match=r"observation_mode='classic'.*adversary_action='index'"):
        raw_env(env_id, observation_mode="classic", adversary_action="scores")


def test_classic_mode_gives_the_adversary_observation_and_action_mask_as_pettingzoo_s_classic_games():
    """Same seed, same moves: the adversary's "observation" is the Dict view without its mask, flattened
    (candidates, then the one-hot completed subtask); its "action_mask" is the Dict mask; the options' is flat."""
    nested_log = play(chain_game(), advance, random_adversary(4), seed=11)
    classic = chain_game(observation_mode="classic")
    nested = raw_env(ChainEnv())
    view = spaces.Dict(
        {key: nested.observation_spaces[ADVERSARY][key] for key in ("candidate_observations", "completed_subtask")}
    )
    rng = np.random.default_rng(4)
    classic.reset(seed=11)
    moves = 0
    for agent, entry in zip(classic.agent_iter(), nested_log):
        observation, _, terminated, truncated, _ = classic.last()
        assert classic.observation_space(agent).contains(observation)
        if agent == OPTIONS:
            expected = spaces.flatten(nested.observation_spaces[OPTIONS], entry["observation"])
            np.testing.assert_array_equal(observation, expected)
        else:
            assert sorted(observation) == ["action_mask", "observation"]
            np.testing.assert_array_equal(observation["action_mask"], entry["observation"]["action_mask"])
            np.testing.assert_array_equal(observation["observation"], spaces.flatten(view, entry["observation"]))
        if terminated or truncated:
            action = None
        elif agent == OPTIONS:
            action = 1
        else:  # a client sampling with PettingZoo's mask, as the classic games are played
            sampled = classic.action_space(agent).sample(mask=observation["action_mask"])
            assert observation["action_mask"][sampled] == 1
            action = int(rng.choice(np.flatnonzero(observation["action_mask"])))
            assert action == entry["action"]
            moves += 1
        classic.step(action)
    assert moves > 0


def test_state_is_both_agents_flattened_observations_in_either_mode():
    for mode in ("dict", "flat"):
        game = raw_env(ChainEnv(length=1), observation_mode=mode)
        with pytest.raises(RuntimeError, match="reset"):
            game.state()
        game.reset(seed=2)
        game.step(1)  # completes the subtask: the adversary's turn, with its candidates in the state
        assert game.agent_selection == ADVERSARY
        dict_spaces = game._dict_spaces
        expected = np.concatenate([spaces.flatten(dict_spaces[a], game._dict_observe(a)) for a in (OPTIONS, ADVERSARY)])
        state = game.state()
        assert game.state_space.contains(state)
        np.testing.assert_array_equal(state, expected)
        assert state[-3:].sum() == 1  # the completed subtask's one-hot closes the state


def test_options_view_refuses_a_flat_game():
    from robust_options.envs.game import OptionsView

    with pytest.raises(ValueError, match="observation_mode='dict'"):
        OptionsView(raw_env(ROOMS, observation_mode="flat"))


def test_parallel_step_without_the_active_agents_action_is_a_clear_error():
    par = parallel_env(ChainEnv(length=1))
    with pytest.raises(RuntimeError, match="reset"):
        par.step({OPTIONS: 1})
    _, infos = par.reset(seed=0)
    assert infos[OPTIONS]["active_agent"] == OPTIONS == infos[ADVERSARY]["active_agent"]
    with pytest.raises(ValueError, match=r"action for 'options', the agent whose turn it is.*got actions for \[\]"):
        par.step({})
    with pytest.raises(ValueError, match=r"got actions for \['adversary'\]"):
        par.step({ADVERSARY: 0})
    with pytest.raises(TypeError, match="actions must be a dict"):
        par.step([1, 0])
    with pytest.raises(ValueError, match=r"actions: \['adversry'\] are not agents of this game"):
        par.step({OPTIONS: 1, "adversry": 0})  # a typo was ignored before
    par.step({OPTIONS: 1})  # the game is intact after the refusals
    assert par.unwrapped.agent_selection == ADVERSARY


# ----------------------------------------------------------------------------- score actions
def test_score_actions_pick_the_highest_scoring_allowed_subtask_ties_to_the_lowest_index():
    game = StagewiseGame(ChainEnv(length=1), adversary_action="scores")
    assert game.action_space(ADVERSARY) == spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert "action_mask" not in game.observation_space(ADVERSARY).spaces
    game.reset(seed=0)
    game.step(1)
    turn = game.observe(ADVERSARY)
    completed = int(turn["completed_subtask"])
    assert turn["allowed_subtasks"][completed] == 0 and turn["allowed_subtasks"].sum() == 2
    first, second = [s for s in range(3) if s != completed]
    for bad in (np.zeros(2), np.array([0.0, np.nan, 0.0]), "b", None):
        with pytest.raises(ValueError):
            game.step(bad)
    assert game.agent_selection == ADVERSARY and game.multitask_env.awaiting_adversary
    scores = np.full(3, -1.0, dtype=np.float32)
    scores[completed] = 1.0  # the masked subtask scores highest: it is passed over
    scores[second] = 0.5
    game.step(scores)
    assert game.observe(OPTIONS)["subtask"] == second
    game.step(1)
    completed = int(game.observe(ADVERSARY)["completed_subtask"])
    game.step(np.zeros(3, dtype=np.float32))  # a tie: the lowest allowed index
    assert game.observe(OPTIONS)["subtask"] == min(s for s in range(3) if s != completed)


@pytest.mark.parametrize("which", ["rooms", "chain"])
def test_a_score_game_plays_as_the_index_game_whose_moves_its_scores_pick(which):
    def build(adversary_action):
        if which == "rooms":
            return game_env(ROOMS, adversary_action=adversary_action), rooms_controller
        return StagewiseGame(ChainEnv(), adversary_action=adversary_action), advance

    index_game, options_policy = build("index")
    index_log = play(index_game, options_policy, random_adversary(4), seed=5)
    score_game, options_policy = build("scores")
    pick = random_adversary(4)
    score_log = play(
        score_game,
        options_policy,
        lambda observation: score_game.unwrapped.adversary_move(pick({"action_mask": observation["allowed_subtasks"]})),
        seed=5,
    )
    assert len(index_log) == len(score_log)
    assert sum(entry["agent"] == ADVERSARY for entry in index_log) >= 3
    for index_entry, score_entry in zip(index_log, score_log):
        assert index_entry["agent"] == score_entry["agent"]
        assert index_entry["rewards"] == score_entry["rewards"]
        if index_entry["agent"] == OPTIONS:
            assert data_equivalence(index_entry["observation"], score_entry["observation"])


@pytest.mark.parametrize("mode", ["dict", "flat"])
@pytest.mark.parametrize("env_id", [ROOMS, "RobustGridRooms-v0"])
def test_pettingzoo_tests_pass_with_score_actions(env_id, mode):
    api_test(game_env(env_id, observation_mode=mode, adversary_action="scores"), num_cycles=300)
    parallel_api_test(parallel_env(env_id, observation_mode=mode, adversary_action="scores"), num_cycles=300)


def test_options_view_answers_a_score_game_s_turns():
    from robust_options.envs.game import OptionsView

    view = OptionsView(raw_env(ROOMS, adversary_action="scores"))
    observation, _ = view.reset(seed=0)
    moves = 0
    for _ in range(200):
        observation, _, terminated, truncated, info = view.step(rooms_controller(observation))
        moves += info.get("next_subtask") is not None
        if terminated or truncated:
            observation, _ = view.reset()
    assert moves >= 3

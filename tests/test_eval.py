"""robust_options.eval.evaluate: adversaries against scripted Rooms policies whose worst case is known.

Two waypoint policies drive the Rooms robot (state = ``obs["observation"] * 6``, action = (speed,
heading / (pi/2))):

* ``SAFE``: leaves every room through the half of the exit that lands in the right half of the next
  room's bottom door (left exit above the middle, right exit below it, top exit right of it), so it
  completes every subtask of every task.
* ``TRAP``: the same, except that it leaves the ``right`` exit above the middle, which lands in the
  side lane of the next room. There it escapes through the lane's west end when the next subtask is
  ``right`` again, and drives into the obstacle otherwise. So it fails exactly when ``right`` is
  followed by another subtask, and the subtask it fails in is that other subtask.
"""

from __future__ import annotations

import itertools
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs.core import Adversary, FixedTaskAdversary, RandomAdversary
from robust_options.envs.rooms import RoomsEnv
from robust_options.eval import (
    EnvPool,
    EpisodeRequest,
    EvaluationResult,
    ExhaustiveAdversary,
    MCTSAdversary,
    MCTSNode,
    count_tasks,
    enumerate_tasks,
    evaluate,
    run_episodes,
)

ENV_ID = "RobustRooms-v0"
LEFT, RIGHT, UP = 0, 1, 2
NAMES = ("left", "right", "up")
TOLERANCE = 1e-3  # far above the float32 rounding of observations


def action_towards(x: float, y: float, target_x: float, target_y: float) -> tuple[float, float]:
    """Move straight towards the target by at most 1 (backwards for westward moves: headings span +-pi/2)."""
    dx, dy = target_x - x, target_y - y
    speed = min(1.0, math.hypot(dx, dy))
    if dx < 0:
        return -speed, math.atan2(-dy, -dx) / (math.pi / 2)
    return speed, math.atan2(dy, dx) / (math.pi / 2)


class WaypointPolicy:
    """A scripted Rooms policy; ``trap_subtask`` (if any) is left through the half leading into the side lane.

    In the side lane it crashes when the current subtask is in ``crash_in`` (default: any subtask but
    ``trap_subtask``) and escapes through the lane's west end otherwise.
    """

    def __init__(self, trap_subtask: int | None = None, crash_in: set[int] | None = None) -> None:
        self.trap_subtask = trap_subtask
        self.crash_in = {s for s in (LEFT, RIGHT, UP) if s != trap_subtask} if crash_in is None else set(crash_in)
        self.calls = 0

    def _exit_offset(self, subtask: int) -> float:
        # The coordinate along the exit's door: these signs land right of the next room's bar.
        safe = {LEFT: 0.5, RIGHT: -0.5, UP: 0.5}[subtask]
        return -safe if subtask == self.trap_subtask else safe

    def act(self, x: float, y: float, subtask: int) -> tuple[float, float]:
        if -3.0 < x < 0.0 and y < -3.0:  # in the side lane, left of the bar
            if subtask in self.crash_in:
                return action_towards(x, y, x + 1.0, y)  # into the bar: a crash
            if y < -3.6:
                return action_towards(x, y, -0.5, -3.5)
            return action_towards(x, y, -3.5, -3.5)  # west, under the bar, out of the lane
        if y < -2.0:  # below the bar: rise into the open room first
            return action_towards(x, y, -3.5, -1.5) if x <= -3.0 else action_towards(x, y, 0.5, -1.5)
        offset = self._exit_offset(subtask)
        if subtask == LEFT:
            lined_up = x <= -3.4 and abs(y - offset) < TOLERANCE
            return action_towards(x, y, -5.5 if lined_up else -3.5, offset)
        if subtask == RIGHT:
            lined_up = x >= 3.4 and abs(y - offset) < TOLERANCE
            return action_towards(x, y, 5.5 if lined_up else 3.5, offset)
        lined_up = y >= 3.4 and abs(x - offset) < TOLERANCE
        return action_towards(x, y, offset, 5.5 if lined_up else 3.5)

    def predict(self, observation, deterministic: bool = True):
        """SB3's signature, on a batch of Dict observations."""
        self.calls += 1
        positions = np.asarray(observation["observation"], dtype=np.float64).reshape(-1, 2) * 6.0
        subtasks = np.asarray(observation["subtask"]).reshape(-1)
        actions = [self.act(p[0], p[1], int(s)) for p, s in zip(positions, subtasks)]
        return np.array(actions, dtype=np.float64), None


SAFE = WaypointPolicy()
TRAP = WaypointPolicy(trap_subtask=RIGHT)
TRAP_RIGHT_UP = WaypointPolicy(trap_subtask=RIGHT, crash_in={UP})  # fails iff `right` is followed by `up`


def trap_outcome(task: tuple[int, ...]) -> tuple[bool, int]:
    """TRAP's (success, subtasks completed) on a task, by construction."""
    for i in range(len(task) - 1):
        if task[i] == RIGHT and task[i + 1] != RIGHT:
            return False, i + 1
    return True, len(task)


ALL_TASKS_5 = list(itertools.product(range(3), repeat=5))
TRAP_SUCCESS_RATE_5 = np.mean([trap_outcome(t)[0] for t in ALL_TASKS_5])  # = 63 / 243


def test_analytic_trap_rate_is_63_of_243():
    assert TRAP_SUCCESS_RATE_5 == pytest.approx(63 / 243)


# ------------------------------------------------------------------------------- exhaustive
def test_exhaustive_safe_policy_never_fails():
    result = evaluate(SAFE, ENV_ID, "exhaustive", length=5, n_episodes=2, seed=0, progress_bar=False)
    assert len(result.task_success_rates) == 243
    assert set(result.task_success_rates.values()) == {1.0}
    assert result.success_rate == 1.0 and result.worst_task_success_rate == 1.0
    assert result.mean_subtasks_completed == 5.0
    assert sum(result.failures_by_subtask.values()) == 0
    assert result.episodes_run == 243 * 2
    assert result.search["mean_task_success_rate"] == 1.0


def test_exhaustive_finds_the_exact_worst_case_of_the_trap():
    result = evaluate(TRAP, ENV_ID, "exhaustive", length=5, n_episodes=2, seed=0, progress_bar=False)
    expected = {"-".join(NAMES[s] for s in task): float(trap_outcome(task)[0]) for task in ALL_TASKS_5}
    assert result.task_success_rates == expected
    assert result.success_rate == 0.0 and result.worst_task_success_rate == 0.0
    # Among the failing tasks the worst completes fewest subtasks (1), then comes first in task order.
    assert result.worst_task == ("right", "left", "left", "left", "left")
    assert result.mean_subtasks_completed == 1.0
    assert result.failures_by_subtask == {"left": 2, "right": 0, "up": 0}
    assert result.failures_by_position == [0, 2, 0, 0, 0]
    assert result.failures_by_kind == {"crash": 2, "timeout": 0}
    assert result.search["mean_task_success_rate"] == pytest.approx(63 / 243)
    # The table says whose episodes the headline counts are: the worst task's 2, of 486 run.
    table = dict(result.summary())
    assert table["episodes (on the worst task)"] == "2" and table["failures by subtask (on the worst task)"] == (
        "left: 2, right: 0, up: 0"
    )
    assert table["env steps"].endswith("(486 episodes in all)")
    z2 = 1.959964**2
    assert result.success_interval == pytest.approx((0.0, z2 / (2 + z2)))  # Wilson's closed form for 0 of 2


def test_exhaustive_respects_successors_and_a_fixed_initial_subtask():
    no_repeat = ~np.eye(3, dtype=bool)
    env = RoomsEnv(successors=no_repeat, initial_subtask="up")
    result = evaluate(SAFE, env, "exhaustive", length=4, n_episodes=1, seed=0, progress_bar=False)
    tasks = [tuple(NAMES.index(n) for n in name.split("-")) for name in result.task_success_rates]
    assert len(tasks) == 2**3 == count_tasks(no_repeat, 4, UP)
    assert all(t[0] == UP and all(a != b for a, b in itertools.pairwise(t)) for t in tasks)
    assert sorted(tasks) == enumerate_tasks(no_repeat, 4, UP)


def test_count_tasks_matches_enumeration():
    successors = np.array([[1, 1, 0], [0, 1, 1], [1, 0, 1]], dtype=bool)
    for length in range(1, 7):
        tasks = enumerate_tasks(successors, length)
        assert len(tasks) == count_tasks(successors, length) == 3 * 2 ** (length - 1)
        assert len(set(tasks)) == len(tasks)
    assert count_tasks(np.ones((3, 3), bool), 40) == 3**40  # exact, no overflow


def test_exhaustive_refuses_a_too_large_task_space_before_running(monkeypatch):
    from robust_options.eval.rollouts import EnvPool

    closed = []
    original = EnvPool.close
    monkeypatch.setattr(EnvPool, "close", lambda pool: (closed.append(pool), original(pool))[1])
    policy = WaypointPolicy()
    with pytest.raises(ValueError, match="exceed max_tasks"):
        evaluate(policy, ENV_ID, "exhaustive", length=12, n_episodes=1, progress_bar=False)
    with pytest.raises(ValueError, match="243 tasks of length 5 exceed max_tasks=100"):
        evaluate(policy, ENV_ID, ExhaustiveAdversary(max_tasks=100), length=5, n_episodes=1, progress_bar=False)
    with pytest.raises(ValueError, match="exceed max_tasks=10"):
        evaluate(
            policy, ENV_ID, "exhaustive", length=3, n_episodes=1, adversary_kwargs={"max_tasks": 10}, progress_bar=False
        )
    assert policy.calls == 0
    assert len(closed) == 3  # every pool the refused evaluations built was closed again


# ------------------------------------------------------------------------------- random
def test_random_adversary_matches_the_analytic_success_rate():
    result = evaluate(TRAP, ENV_ID, "random", length=5, n_episodes=600, seed=0, progress_bar=False)
    low, high = result.success_interval
    assert low <= TRAP_SUCCESS_RATE_5 <= high
    assert high - low < 0.08
    completed = np.array([trap_outcome(t)[1] for t in ALL_TASKS_5], dtype=float)
    standard_error = completed.std() / math.sqrt(600)
    assert abs(result.mean_subtasks_completed - completed.mean()) < 4 * standard_error
    # The trap never fails in its first subtask nor in `right` itself.
    assert result.failures_by_position[0] == 0
    assert result.failures_by_subtask["right"] == 0
    assert result.failures_by_subtask["left"] + result.failures_by_subtask["up"] == 600 - result.successes
    assert result.worst_task is None and result.search is None


def test_random_adversary_on_the_safe_policy():
    result = evaluate(SAFE, ENV_ID, "random", length=5, n_episodes=50, seed=3, progress_bar=False)
    assert result.success_rate == 1.0 and result.mean_subtasks_completed == 5.0
    assert result.success_interval[1] == 1.0


# ------------------------------------------------------------------------------- MCTS
def test_mcts_finds_a_failing_task_when_one_exists():
    result = evaluate(
        TRAP,
        ENV_ID,
        "mcts",
        length=5,
        n_episodes=20,
        seed=0,
        adversary_kwargs={"n_simulations": 200},
        progress_bar=False,
    )
    assert result.worst_task_success_rate == 0.0 == result.success_rate
    task = tuple(NAMES.index(n) for n in result.worst_task)
    assert not trap_outcome(task)[0]
    assert result.search["simulations"] == 200
    assert result.episodes_run == 220
    assert result.env_steps > result.search["env_steps"] > 0


def test_mcts_concentrates_its_simulations_on_failing_tasks():
    # TRAP_RIGHT_UP fails on 99 of the 243 tasks (those containing right -> up): 41% under a random adversary.
    random = evaluate(TRAP_RIGHT_UP, ENV_ID, "random", length=5, n_episodes=300, seed=0, progress_bar=False)
    assert random.success_interval[0] <= 144 / 243 <= random.success_interval[1]
    result = evaluate(
        TRAP_RIGHT_UP,
        ENV_ID,
        "mcts",
        length=5,
        n_episodes=20,
        seed=0,
        adversary_kwargs={"n_simulations": 300},
        progress_bar=False,
    )
    assert result.success_rate == 0.0
    names = result.worst_task
    assert any(a == "right" and b == "up" for a, b in itertools.pairwise(names))
    assert result.search["failure_rate"] > 0.75  # versus 0.41 for uniformly random tasks


def test_mcts_reports_no_failure_for_the_safe_policy():
    result = evaluate(
        SAFE, ENV_ID, MCTSAdversary(n_simulations=100, seed=1), length=5, n_episodes=10, progress_bar=False
    )
    assert result.success_rate == 1.0
    assert result.search["failures"] == 0
    assert len(result.worst_task) == 5


def test_mcts_is_seeded_and_parallel_search_also_finds_the_trap():
    first = evaluate(
        TRAP,
        ENV_ID,
        MCTSAdversary(n_simulations=120, n_parallel=8),
        length=5,
        n_episodes=10,
        seed=5,
        progress_bar=False,
    )
    again = evaluate(
        TRAP,
        ENV_ID,
        MCTSAdversary(n_simulations=120, n_parallel=8),
        length=5,
        n_episodes=10,
        seed=5,
        progress_bar=False,
    )
    assert first.worst_task == again.worst_task and first.search == again.search
    assert first.success_rate == 0.0


def test_uct_scores_and_greedy_choice():
    parent = MCTSNode(None, 0, visits=20)
    children = parent.expand([LEFT, RIGHT, UP])
    children[LEFT].visits, children[LEFT].failures = 10, 9.0
    children[RIGHT].visits, children[RIGHT].failures = 10, 1.0
    assert children[UP].ucb(20, 1.414) == math.inf
    assert children[LEFT].ucb(20, 1.414) == pytest.approx(0.9 + 1.414 * math.sqrt(math.log(20) / 10))
    children[RIGHT].pending = 5  # virtual loss: in-flight simulations count as visits without failure
    assert children[RIGHT].ucb(20, 0.0) == pytest.approx(1 / 15)
    assert parent.best_child() is children[LEFT]  # most failures; the unvisited child is never picked
    children[RIGHT].failures = 9.0
    children[RIGHT].visits = 12
    assert parent.best_child() is children[RIGHT]  # equal failures: more visits wins


def test_mcts_search_expands_at_most_one_node_per_simulation_and_follows_its_tree():
    env = gym.make(ENV_ID)
    adversary = MCTSAdversary(n_simulations=60, c=1.414, seed=2)
    found = adversary.search(TRAP, EnvPool.from_env(ENV_ID), 5)
    # The root and its three children exist from the start; each simulation expands at most one node.
    assert 4 <= found.tree_size <= 4 + 3 * 60
    assert adversary.root.visits == 60 and adversary.root.pending == 0
    assert sum(c.visits for c in adversary.root.children.values()) == 60
    # As an installed adversary it replays the tree's most-failing path.
    env.unwrapped.set_adversary(adversary)
    observation, _ = env.reset(seed=0, options={"initial_subtask": adversary.initial_subtask(), "max_subtasks": 5})
    history = [adversary.initial_subtask()]
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = TRAP.predict({key: np.asarray(value)[None] for key, value in observation.items()})
        observation, _, terminated, truncated, info = env.step(action[0])
        if info.get("next_subtask") is not None:
            history.append(info["next_subtask"])
    assert tuple(history) == found.task[: len(history)]
    assert info["is_success"] is False


# ------------------------------------------------------------------------------- adversary objects
class RepeatAdversary(Adversary):
    """Always asks for the subtask just completed again."""

    def choose(self, context):
        return context.completed_subtask


class AlwaysLeftAdversary(Adversary):
    def choose(self, context):
        return LEFT


def test_per_step_adversary_objects():
    repeat = evaluate(TRAP, ENV_ID, RepeatAdversary(), length=5, n_episodes=30, seed=0, progress_bar=False)
    assert repeat.adversary == "RepeatAdversary" and repeat.success_rate == 1.0
    left = evaluate(TRAP, ENV_ID, AlwaysLeftAdversary(), length=4, n_episodes=300, seed=0, progress_bar=False)
    # Uniform first subtask; the trap fails iff it is `right` (then left follows).
    assert left.success_interval[0] <= 2 / 3 <= left.success_interval[1]
    assert left.failures_by_subtask == {"left": 300 - left.successes, "right": 0, "up": 0}
    fixed = evaluate(
        TRAP, ENV_ID, FixedTaskAdversary([UP, RIGHT, RIGHT, UP]), length=4, n_episodes=5, progress_bar=False
    )
    assert fixed.success_rate == 0.0 and fixed.mean_subtasks_completed == 3.0
    assert fixed.failures_by_position == [0, 0, 0, 5]
    explicit_random = evaluate(TRAP, ENV_ID, RandomAdversary(), length=5, n_episodes=40, seed=1, progress_bar=False)
    by_name = evaluate(TRAP, ENV_ID, "random", length=5, n_episodes=40, seed=1, progress_bar=False)
    assert explicit_random.successes == by_name.successes and explicit_random.adversary == "random"


# ------------------------------------------------------------------------------- batching, seeding, envs
def _comparable(result: EvaluationResult) -> dict:
    data = result.to_dict()
    data.pop("wall_time_s")
    data.pop("env_steps_per_second")
    return data


def test_results_do_not_depend_on_the_batch_size_and_are_seeded():
    results = [
        _comparable(
            evaluate(TRAP, ENV_ID, "random", length=5, n_episodes=40, seed=11, batch_size=b, progress_bar=False)
        )
        for b in (1, 7, 128)
    ]
    assert results[0] == results[1] == results[2]


def test_one_predict_call_per_step_for_the_whole_batch():
    policy = WaypointPolicy()
    result = evaluate(policy, ENV_ID, "random", length=2, n_episodes=32, seed=0, batch_size=32, progress_bar=False)
    # 32 safe episodes of the same length run in lockstep: far fewer calls than env steps.
    assert policy.calls * 32 >= result.env_steps > policy.calls * 16


def test_on_step_sees_every_reset_and_step_with_the_env_that_took_it():
    pool = EnvPool.from_env(ENV_ID)
    requests = [EpisodeRequest(options={"task": ["right", "up"]}, seed=seed) for seed in range(6)]
    seen = []
    starts = []

    def on_step(env, info):
        seen.append(info)
        if info is None or info.get("next_subtask") is not None:
            starts.append(env.unwrapped.current_subtask)

    steps = run_episodes(SAFE, pool, requests, batch_size=4, on_step=on_step)
    assert sum(info is None for info in seen) == len(requests)  # one call per reset
    assert len(seen) - len(requests) == steps  # and one per env step
    assert starts.count(RIGHT) == starts.count(UP) == len(requests)  # each subtask starts once per episode


def test_the_training_episode_cap_is_lifted_for_long_tasks():
    training_env = gym.make(ENV_ID)  # capped at 150 steps; 20 subtasks take about 190
    assert training_env.unwrapped.max_episode_steps == 150
    result = evaluate(SAFE, training_env, "random", length=20, n_episodes=3, seed=0, progress_bar=False)
    assert result.success_rate == 1.0 and result.env_id == ENV_ID
    capped = evaluate(
        SAFE, training_env, "random", length=20, n_episodes=3, seed=0, lift_episode_cap=False, progress_bar=False
    )
    assert capped.success_rate == 0.0 and capped.failures_by_kind["timeout"] == 3
    # The caller's env is left as it was.
    assert training_env.unwrapped.max_episode_steps == 150
    assert isinstance(training_env.unwrapped.adversary, RandomAdversary)


def test_env_instances_factories_and_kwargs():
    direct = evaluate(TRAP, RoomsEnv(), "random", length=3, n_episodes=30, seed=4, progress_bar=False)
    factory = evaluate(TRAP, lambda: RoomsEnv(), "random", length=3, n_episodes=30, seed=4, progress_bar=False)
    by_id = evaluate(TRAP, ENV_ID, "random", length=3, n_episodes=30, seed=4, progress_bar=False)
    assert direct.successes == factory.successes == by_id.successes
    fixed_start = evaluate(
        TRAP,
        ENV_ID,
        "random",
        length=3,
        n_episodes=30,
        seed=4,
        env_kwargs={"initial_subtask": "right"},
        progress_bar=False,
    )
    assert fixed_start.env_kwargs == {"initial_subtask": "right"}
    # Starting in `right`, the trap succeeds only on right-right-right: probability 1/9.
    assert fixed_start.success_interval[0] <= 1 / 9 <= fixed_start.success_interval[1]


def test_sampled_actions_are_seeded_without_touching_the_global_torch_generator():
    import torch
    from stable_baselines3 import SAC

    model = SAC("MultiInputPolicy", gym.make(ENV_ID), seed=0, policy_kwargs={"net_arch": [16, 16]})
    state = torch.get_rng_state()
    runs = [
        evaluate(model, ENV_ID, "random", length=2, n_episodes=16, seed=9, deterministic=False, progress_bar=False)
        for _ in range(2)
    ]
    assert torch.equal(state, torch.get_rng_state())
    assert _comparable(runs[0]) == _comparable(runs[1])
    assert runs[0].deterministic is False


def test_torch_runs_on_one_thread_during_evaluation_and_is_restored():
    import torch

    class ThreadProbe(WaypointPolicy):
        def predict(self, observation, deterministic=True):
            self.seen = torch.get_num_threads()
            return super().predict(observation, deterministic)

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        probe = ThreadProbe()
        evaluate(probe, ENV_ID, "random", length=1, n_episodes=2, progress_bar=False)
        assert probe.seen == 1 and torch.get_num_threads() == 2
        evaluate(probe, ENV_ID, "random", length=1, n_episodes=2, torch_threads=None, progress_bar=False)
        assert probe.seen == 2
    finally:
        torch.set_num_threads(before)


def test_result_is_serialisable():
    result = evaluate(
        TRAP, ENV_ID, "mcts", length=3, n_episodes=5, adversary_kwargs={"n_simulations": 30}, progress_bar=False
    )
    data = json.loads(result.to_json())
    assert data["worst_task"] == list(result.worst_task)
    assert EvaluationResult.from_dict(data) == result
    labels = [label for label, _ in result.summary()]
    assert "P(complete task)" in labels and "worst task" in labels


# ------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("length", [0, -3])
def test_length_below_one_is_refused(length):
    with pytest.raises(ValueError, match="length must be a positive integer"):
        evaluate(SAFE, ENV_ID, "random", length=length, n_episodes=1, progress_bar=False)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="unknown adversary 'minimax'"):
        evaluate(SAFE, ENV_ID, "minimax", length=2, progress_bar=False)
    with pytest.raises(TypeError, match="adversary must be"):
        evaluate(SAFE, ENV_ID, 42, length=2, progress_bar=False)
    with pytest.raises(ValueError, match="n_episodes must be a positive integer"):
        evaluate(SAFE, ENV_ID, "random", length=2, n_episodes=0, progress_bar=False)
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        evaluate(SAFE, ENV_ID, "random", length=2, batch_size=0, progress_bar=False)
    with pytest.raises(TypeError, match="predict"):
        evaluate(object(), ENV_ID, "random", length=2, progress_bar=False)
    with pytest.raises(ValueError, match="unknown env id"):
        evaluate(SAFE, "NoSuchEnv-v0", "random", length=2, progress_bar=False)
    with pytest.raises(TypeError, match="multi-task contract"):
        evaluate(SAFE, gym.make("CartPole-v1"), "random", length=2, progress_bar=False)
    with pytest.raises(ValueError, match="adversary_kwargs can only be given with an adversary name"):
        evaluate(SAFE, ENV_ID, MCTSAdversary(), length=2, adversary_kwargs={"c": 1.0}, progress_bar=False)
    with pytest.raises(ValueError, match="n_simulations must be a positive integer"):
        MCTSAdversary(n_simulations=0)
    with pytest.raises(ValueError, match="c must be a finite number"):
        MCTSAdversary(c=-1.0)
    with pytest.raises(ValueError, match="fewer than length"):
        evaluate(SAFE, ENV_ID, FixedTaskAdversary([LEFT]), length=2, progress_bar=False)


def test_a_policy_returning_the_wrong_batch_is_refused():
    class Broken:
        def predict(self, observation, deterministic=True):
            return np.zeros((1, 2)), None

    with pytest.raises(ValueError, match="one action per row"):
        evaluate(Broken(), ENV_ID, "random", length=2, n_episodes=4, batch_size=4, progress_bar=False)

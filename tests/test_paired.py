"""PAIRED: GAE, regret and REINFORCE against hand computations, per-subtask routing, save/load, seeding."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos.baselines.paired import (
    PAIRED,
    PerSubtaskActorCritic,
    StackedAdam,
    TaskAdversary,
    compute_gae,
)
from robust_options.envs.core import MultiTaskEnv
from robust_options.envs.rooms import RoomsEnv


class LineEnv(MultiTaskEnv):
    """A hand-built two-subtask env: ``easy`` completes on any step, ``hard`` needs x >= 0.9 from x = 0.

    The position moves by ``0.3 * a`` (a in [-1, 1]); each subtask restarts at x = 0 (the jump).
    Reward -0.1 per step, bonus B = 1; 5 steps per subtask. An untrained Gaussian policy rarely
    completes ``hard`` in time; one that has learned to push right does it in 3 steps.
    """

    def __init__(self) -> None:
        super().__init__(
            observation_space=spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32),
            action_space=spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32),
            subtasks=("easy", "hard"),
            completion_bonus=1.0,
            gamma=0.99,
            subtask_time_limit=5,
            max_episode_steps=40,
        )

    def _sample_initial_state(self, subtask):
        return 0.0

    def _check_initial_state(self, state, subtask):
        return float(state)

    def _transition(self, state, action, subtask):
        return float(np.clip(state + 0.3 * float(action[0]), -2.0, 2.0)), -0.1, False

    def _is_complete(self, state, subtask):
        return subtask == 0 or state >= 0.9

    def _jump(self, state, completed, next_subtask):
        return 0.0

    def _observe(self, state, subtask):
        return np.array([state], dtype=np.float32)


def test_gae_matches_brute_force():
    rng = np.random.default_rng(0)
    n, gamma, lam = 12, 0.9, 0.8
    rewards, values = rng.normal(size=n), rng.normal(size=n)
    dones = np.zeros(n)
    dones[[3, 8]] = 1.0
    last_value = 0.7
    got = compute_gae(rewards, values, dones, last_value, gamma, lam)
    next_values = np.append(values[1:], last_value) * (1 - dones)
    deltas = rewards + gamma * next_values - values
    expected = np.zeros(n)
    for t in range(n):
        total, weight = 0.0, 1.0
        for u in range(t, n):  # sum over the rest of t's episode
            total += weight * deltas[u]
            if dones[u]:
                break
            weight *= gamma * lam
        expected[t] = total
    np.testing.assert_allclose(got, expected, rtol=1e-10)


def test_regret_is_best_antagonist_minus_mean_protagonist():
    assert PAIRED.regret([1.0, 4.0, 2.5], [0.5, 1.5]) == pytest.approx(3.0)
    assert PAIRED.regret([-3.0], [-1.0, -5.0]) == pytest.approx(0.0)


def test_reinforce_gradient_matches_hand_computation():
    successors = np.array([[False, True, True], [True, True, True], [True, False, True]])
    adversary = TaskAdversary(3, successors, learning_rate=1e-3)
    with th.no_grad():
        adversary.logits.copy_(th.as_tensor(np.random.default_rng(1).normal(size=(3, 3)), dtype=th.float32))
    tasks = [(0, 1, 2), (2, 0, 2), (1, 1, 0)]
    regrets = [2.0, -1.0, 0.5]
    loss = adversary.loss(th.as_tensor(tasks), th.as_tensor(regrets))
    loss.backward()
    logits = adversary.logits.detach().numpy().astype(np.float64)
    expected = np.zeros_like(logits)
    expected_loss = 0.0
    for task, regret in zip(tasks, regrets, strict=True):
        for position, subtask in enumerate(task):
            allowed = np.ones(3, bool) if position == 0 else successors[task[position - 1]]
            p = np.where(allowed, np.exp(logits[position]), 0.0)
            p /= p.sum()
            expected_loss -= regret * np.log(p[subtask])
            expected[position] -= regret * (np.eye(3)[subtask] - p)  # d(-R log p_k)/d logits
    assert loss.item() == pytest.approx(expected_loss, rel=1e-5)
    np.testing.assert_allclose(adversary.logits.grad.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_adversary_samples_only_allowed_successors():
    successors = ~np.eye(3, dtype=bool)
    adversary = TaskAdversary(6, successors, learning_rate=1e-3)
    generator = th.Generator().manual_seed(0)
    for _ in range(50):
        task = adversary.sample(generator)
        assert len(task) == 6 and all(a != b for a, b in itertools.pairwise(task))
    assert th.isfinite(adversary.log_prob(th.as_tensor([task]))).all()
    assert adversary.log_prob(th.as_tensor([[0, 0, 1, 2, 0, 1]])).item() == -np.inf  # a masked repeat


def _rollout(subtasks: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = len(subtasks)
    return dict(
        features=rng.normal(size=(n, 2)).astype(np.float32),
        subtask=subtasks.astype(np.int64),
        actions=rng.normal(size=(n, 2)).astype(np.float32),
        log_probs=rng.normal(size=n).astype(np.float32) - 2,
        values=rng.normal(size=n).astype(np.float32),
        advantages=rng.normal(size=n).astype(np.float32),
    )


@pytest.mark.parametrize("state_dependent_std", [True, False])
def test_a_batch_of_one_subtask_leaves_the_others_weights_untouched(state_dependent_std):
    model = PAIRED(RoomsEnv(), seed=0, state_dependent_std=state_dependent_std)
    agent = model.protagonist
    rng = np.random.default_rng(0)
    agent.update(_rollout(rng.integers(0, 3, size=256)), rng)  # every subtask: Adam moments now non-zero
    before = {name: p.detach().clone() for name, p in agent.network.named_parameters()}
    agent.update(_rollout(np.zeros(256), seed=1), rng)  # subtask 0 only
    for name, p in agent.network.named_parameters():
        assert not th.equal(p[0], before[name][0]), name
        assert th.equal(p[1:], before[name][1:]), name


def test_stacked_adam_is_one_adam_per_subtask():
    weight = th.nn.Parameter(th.randn(3, 4, 2))
    reference = th.nn.Parameter(weight.detach()[1].clone())
    stacked, plain = StackedAdam([weight], lr=0.1), th.optim.Adam([reference], lr=0.1)
    for step in range(4):
        grad = th.randn(3, 4, 2)
        weight.grad, reference.grad = grad.clone(), grad[1].clone()
        active = th.tensor([step % 2 == 0, True, False])
        stacked.step(active)
        plain.step()
    th.testing.assert_close(weight.detach()[1], reference.detach())


def test_routing_evaluates_each_row_with_its_subtask():
    network = PerSubtaskActorCritic(3, 2, spaces.Box(-2.0, 2.0, shape=(1,)), [8])
    features = th.randn(5, 2)
    subtask = th.tensor([0, 2, 1, 2, 0])
    mean, std, value = network(features, subtask)
    for row in range(5):
        single = network(features[row : row + 1].repeat(1, 1), subtask[row : row + 1])
        th.testing.assert_close(mean[row], single[0][0])
        th.testing.assert_close(value[row], single[2][0])
    assert (mean.abs() <= 2.0).all()  # bound * tanh


@pytest.mark.parametrize("state_dependent_std", [True, False])
def test_per_step_inference_is_forward_bit_for_bit(state_dependent_std):
    network = PerSubtaskActorCritic(3, 2, spaces.Box(-1.0, 1.0, shape=(2,)), [64, 64], state_dependent_std)
    features = th.rand(40, 2) * 2 - 1
    subtask = th.arange(40) % 3
    for row in range(40):
        with th.no_grad():
            expected = network(features[row : row + 1], subtask[row : row + 1])
        with th.inference_mode():
            got = network.forward_one(features[row : row + 1], int(subtask[row]))
        for a, b in zip(got, expected, strict=True):
            assert a.shape == b.shape and th.equal(a, b)


def test_rooms_actors_have_one_learnt_log_std_per_subtask():
    """On Rooms the log-std does not depend on the state (docs/baselines.md: why); elsewhere it does (the authors')."""
    observations = th.tensor([[0.08, -0.67], [-0.5, 0.0], [0.3, 0.6]])
    rooms = PAIRED("RobustRooms-v0", seed=0)
    assert rooms.settings["state_dependent_std"] is False
    network = rooms.protagonist.network
    assert network.log_std is None and tuple(network.free_log_std.shape) == (3, 1, 2)
    with th.no_grad():
        network.free_log_std[1] = -1.0
        _, std, _ = network(observations, th.tensor([0, 0, 0]))
        assert th.equal(std, th.ones(3, 2))  # exp(0): SB3's initial std
        _, std, _ = network(observations, th.tensor([1, 1, 1]))
        th.testing.assert_close(std, th.full((3, 2), float(np.exp(-1.0))))
    authors = PAIRED(RoomsEnv(), seed=0)  # no registered id: the common settings
    assert authors.settings["state_dependent_std"] is True
    with th.no_grad():
        _, std, _ = authors.protagonist.network(observations, th.tensor([0, 0, 0]))
    assert not th.equal(std[0], std[1])
    # A model saved before the option existed had the authors' head, and loads with it.
    data = {**rooms._save_data(), "seed": 0}
    data["settings"] = {k: v for k, v in data["settings"].items() if k != "state_dependent_std"}
    assert PAIRED._from_saved(data, None).protagonist.network.log_std is not None


def test_rewards_are_shaped_as_the_authors():
    model = PAIRED(LineEnv(), seed=0, n_steps=64, task_length=2, shaping_bonus=3.0)
    rollout, returns, completions = model.collect(model.protagonist, (0, 0))
    # "easy" completes on every step: -0.1 + 2 * 3 in place of the env's -0.1 + 1; two steps per episode.
    assert completions == 64 and len(returns) == 32
    assert returns[0] == pytest.approx(5.9 + 0.99 * 5.9)
    # A time-out (5 steps of "hard" without reaching x >= 0.9) costs the timeout penalty.
    model = PAIRED(LineEnv(), seed=0, n_steps=64, task_length=1, shaping_bonus=3.0, timeout_penalty=7.0)
    _, returns, _ = model.collect(model.protagonist, (1,))
    timed_out = sum(-0.1 * 0.99**t for t in range(5)) - 7.0 * 0.99**4
    assert any(r == pytest.approx(timed_out) for r in returns)
    assert PAIRED(LineEnv(), seed=0, shaping_bonus=3.0).settings["timeout_penalty"] == 3.0


def test_same_seed_same_run_and_save_load(tmp_path):
    kwargs = dict(n_steps=128, batch_size=64, adversary_batch_size=2, adversary_updates=2, net_arch=[8])
    first = PAIRED(RoomsEnv(), seed=4, **kwargs).learn(4 * 256)
    second = PAIRED(RoomsEnv(), seed=4, **kwargs).learn(4 * 256)
    assert first.iteration_log == second.iteration_log and first.num_timesteps == 1024
    th.testing.assert_close(first.adversary.logits, second.adversary.logits, rtol=0, atol=0)
    assert not th.equal(first.adversary.logits, th.zeros(5, 3))  # it learned
    first.save(tmp_path / "paired.zip")
    loaded = PAIRED.load(tmp_path / "paired.zip")  # no env
    observation = {"observation": np.array([[0.1, -0.6], [0.0, 0.2]], np.float32), "subtask": np.array([2, 0])}
    np.testing.assert_array_equal(loaded.predict(observation)[0], first.predict(observation)[0])
    assert loaded.predict({"observation": np.zeros(2, np.float32), "subtask": 1})[0].shape == (2,)
    assert loaded.num_timesteps == 1024 and loaded.settings == first.settings
    # Loaded with an env, it goes on exactly as the original.
    resumed = PAIRED.load(tmp_path / "paired.zip", env=RoomsEnv())
    copy.deepcopy(first).learn(512, reset_num_timesteps=False)
    first.learn(512, reset_num_timesteps=False)
    resumed.learn(512, reset_num_timesteps=False)
    assert resumed.iteration_log[-2:] == first.iteration_log[-2:]
    with pytest.raises(ValueError, match="no env"):
        loaded.learn(10)


def test_paper_settings():
    model = PAIRED("RobustRooms-v0", seed=0)
    s = model.settings
    assert (s["learning_rate"], s["n_steps"], s["batch_size"], s["n_epochs"], s["clip_range"]) == (
        0.02,
        512,
        128,
        4,
        0.1,
    )
    assert (s["vf_coef"], s["ent_coef"], s["max_grad_norm"], s["adversary_learning_rate"]) == (0.5, 0.005, 0.5, 3e-3)
    assert (s["gamma"], s["gae_lambda"], s["net_arch"], s["task_length"]) == (0.99, 0.95, [64, 64], 5)
    assert tuple(model.adversary.logits.shape) == (5, 3) and not model.adversary.logits.any()


def test_evaluate_scores_the_protagonist():
    from robust_options.eval.evaluate import evaluate

    model = PAIRED("RobustRooms-v0", seed=0)
    result = evaluate(model, "RobustRooms-v0", adversary="random", length=2, n_episodes=4, progress_bar=False)
    assert result.n_episodes == 4


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(learning_rate=-1.0), "learning_rate"),
        (dict(n_steps=0), "n_steps"),
        (dict(gamma=1.0), "gamma"),
        (dict(net_arch=[]), "net_arch"),
        (dict(clip_range=0.0), "clip_range"),
        (dict(normalize_advantage="yes"), "normalize_advantage"),
        (dict(state_dependent_std=1), "state_dependent_std"),
        (dict(fixed_task=["left", "down"]), "unknown subtask"),
        (dict(fixed_task=["left"], task_length=3), "fixed_task"),
        (dict(seed=2**32), "seed"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PAIRED(RoomsEnv(), **kwargs)


def test_a_discrete_action_env_is_refused():
    from robust_options.envs.finite import GridRoomsEnv

    with pytest.raises(TypeError, match="Box action space"):
        PAIRED(GridRoomsEnv())


@pytest.mark.slow
def test_adversary_moves_towards_the_subtask_hard_for_the_protagonist():
    """A protagonist that cannot learn (lr 0) and an antagonist that can: the regret is high on ``hard``."""
    model = PAIRED(
        LineEnv(),
        seed=0,
        task_length=1,
        learning_rate=0.01,
        n_steps=128,
        batch_size=64,
        net_arch=[16],
        shaping_bonus=1.0,
        adversary_batch_size=4,
        adversary_updates=4,
        adversary_learning_rate=0.05,
    )
    for group in model.protagonist.optimizer.param_groups:
        group["lr"] = 0.0
    model.learn(40 * 256)
    assert model.adversary.probabilities()[0, 1] > 0.8, model.adversary.probabilities()
    hard = [r["regret"] for r in model.iteration_log if r["task"] == ["hard"]]
    easy = [r["regret"] for r in model.iteration_log if r["task"] == ["easy"]]
    assert hard and easy and np.mean(hard) > np.mean(easy) + 1.0


@pytest.mark.slow
@pytest.mark.parametrize("subtask", ["left", "right", "up"])
def test_protagonist_learns_each_rooms_subtask_but_left_at_the_paper_s_step_size(subtask):
    """``right`` and ``up`` are learnt in 60k steps at lr 0.02; ``left`` is not: PPO settles into
    crashing at once, the best policy that never completes under the authors' shaping
    (docs/baselines.md, PAIRED verification; measured 0.00, 100 crashes of 100 episodes). A change
    that makes ``left`` learnable here fails this test, and the page must say so."""
    from robust_options.envs.core import FixedTaskAdversary
    from robust_options.eval.evaluate import evaluate

    model = PAIRED("RobustRooms-v0", seed=0, fixed_task=[subtask] * 5).learn(60_000)
    index = model.subtasks.index(subtask)
    result = evaluate(
        model,
        "RobustRooms-v0",
        adversary=FixedTaskAdversary([index]),
        length=1,
        n_episodes=100,
        progress_bar=False,
        env_kwargs=dict(initial_subtask=subtask),
    )
    if subtask == "left":
        assert result.success_rate < 0.9 and result.failures_by_kind["crash"] >= 0.9 * (100 - result.successes)
    else:
        assert result.success_rate >= 0.9

"""MADDPG: the update against hand computations, the robust-options game, save/load, seeding, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos.baselines.maddpg import ADVERSARY, MADDPG, OPTIONS, RobustOptionsParallelEnv
from robust_options.envs.rooms import RoomsEnv

# Rooms with the adversary barred from repeating a subtask: a mask that actually masks.
NO_REPEAT = ~np.eye(3, dtype=bool)


def linear_model(**kwargs) -> MADDPG:
    """Linear actors and critics (no hidden layer), so the update can be written out by hand."""
    return MADDPG(RoomsEnv(), net_arch=[], seed=3, **kwargs)


def tiny_batch(model: MADDPG, n: int = 4) -> dict[str, th.Tensor]:
    rng = np.random.default_rng(0)
    batch = {}
    for agent in model.agents:
        name = agent.name
        batch[f"{name}/obs"] = th.as_tensor(rng.normal(size=(n, 5)), dtype=th.float32)
        batch[f"{name}/next_obs"] = th.as_tensor(rng.normal(size=(n, 5)), dtype=th.float32)
        batch[f"{name}/reward"] = th.as_tensor(rng.normal(size=n), dtype=th.float32)
        batch[f"{name}/terminated"] = th.as_tensor([0.0, 1.0, 0.0, 0.0][:n])
    batch[f"{OPTIONS}/action"] = th.as_tensor(rng.uniform(-1, 1, size=(n, 2)), dtype=th.float32)
    batch[f"{ADVERSARY}/action"] = th.eye(3)[[0, 2, 1, 2][:n]]
    batch[f"{ADVERSARY}/mask"] = th.ones(n, 3)
    batch[f"{ADVERSARY}/next_mask"] = th.as_tensor([[1, 1, 0], [1, 1, 1], [0, 1, 1], [1, 0, 1]][:n], dtype=th.float32)
    return batch


def weights(layer: th.nn.Module) -> tuple[np.ndarray, np.ndarray]:
    linear = layer[0]
    return linear.weight.detach().numpy().astype(np.float64), linear.bias.detach().numpy().astype(np.float64)


def test_critic_target_matches_hand_computation():
    model = linear_model()
    batch = tiny_batch(model)
    state = model.generator.get_state()
    target = model.critic_target(model.agents[1], batch).numpy()  # the adversary's critic

    noise_source = th.Generator()
    noise_source.set_state(state)
    # The target actors draw in agent order: the options' Gaussian noise, then the adversary's Gumbel noise.
    gaussian = th.randn((4, 2), generator=noise_source).numpy().astype(np.float64)
    uniform = th.rand((4, 3), generator=noise_source).clamp(1e-20, 1 - 1e-7).numpy().astype(np.float64)
    w, b = weights(model.actor_targets[OPTIONS])
    out = batch[f"{OPTIONS}/next_obs"].numpy() @ w.T + b
    mean, log_std = out[:, :2], np.clip(out[:, 2:], -20, 2)
    options_action = np.tanh(mean + np.exp(log_std) * gaussian)  # the box is [-1, 1]^2
    w, b = weights(model.actor_targets[ADVERSARY])
    logits = batch[f"{ADVERSARY}/next_obs"].numpy() @ w.T + b
    logits = np.where(batch[f"{ADVERSARY}/next_mask"].numpy() > 0, logits, -1e9)
    choice = np.argmax(logits - np.log(-np.log(uniform)), axis=1)
    assert all(batch[f"{ADVERSARY}/next_mask"].numpy()[np.arange(4), choice] == 1)
    x = np.concatenate(
        [
            batch[f"{OPTIONS}/next_obs"].numpy(),
            batch[f"{ADVERSARY}/next_obs"].numpy(),
            options_action,
            np.eye(3)[choice],
        ],
        axis=1,
    )
    w, b = weights(model.critic_targets[ADVERSARY])
    next_q = (x @ w.T + b)[:, 0]
    expected = batch[f"{ADVERSARY}/reward"].numpy() + 0.95 * (1 - batch[f"{ADVERSARY}/terminated"].numpy()) * next_q
    np.testing.assert_allclose(target, expected, rtol=1e-5, atol=1e-5)
    assert target[1] == pytest.approx(float(batch[f"{ADVERSARY}/reward"][1]))  # terminated: no bootstrap


def test_options_actor_gradient_matches_hand_computation():
    model = linear_model()
    batch = tiny_batch(model)
    agent = model.agents[0]
    state = model.generator.get_state()
    loss = model.actor_loss(agent, batch)
    model.actors[OPTIONS].zero_grad()
    loss.backward()
    grad_w = model.actors[OPTIONS][0].weight.grad.numpy()

    noise_source = th.Generator()
    noise_source.set_state(state)
    eps = th.randn((4, 2), generator=noise_source).numpy().astype(np.float64)
    o = batch[f"{OPTIONS}/obs"].numpy().astype(np.float64)
    w, b = weights(model.actors[OPTIONS])
    out = o @ w.T + b
    mean, log_std = out[:, :2], out[:, 2:]
    assert np.all(np.abs(log_std) < 2)  # inside the clamp, so its derivative is 1
    u = mean + np.exp(log_std) * eps
    critic_w, _ = weights(model.critics[OPTIONS])
    c_action = critic_w[0, 10:12]  # critic input: obs (5) + obs (5) + options action (2) + one-hot (3)
    d_action = -c_action / 4 * (1 - np.tanh(u) ** 2)  # d(-mean Q)/d action, through tanh
    d_out = np.concatenate([d_action, d_action * np.exp(log_std) * eps], axis=1)
    d_out += model.policy_regularization * 2 * out / out.size
    np.testing.assert_allclose(grad_w, d_out.T @ o, rtol=1e-4, atol=1e-6)


def test_adversary_actor_gradient_is_the_exact_expectation():
    model = linear_model()
    batch = tiny_batch(model)
    batch[f"{ADVERSARY}/mask"] = batch[f"{ADVERSARY}/next_mask"].clone()
    agent = model.agents[1]
    assert agent.kind == "softmax"
    loss = model.actor_loss(agent, batch)
    model.actors[ADVERSARY].zero_grad()
    loss.backward()
    grad_w = model.actors[ADVERSARY][0].weight.grad.numpy()

    o = batch[f"{ADVERSARY}/obs"].numpy().astype(np.float64)
    w, b = weights(model.actors[ADVERSARY])
    logits = o @ w.T + b
    mask = batch[f"{ADVERSARY}/mask"].numpy()
    p = np.exp(logits - logits.max(1, keepdims=True)) * mask
    p /= p.sum(1, keepdims=True)
    critic_w, _ = weights(model.critics[ADVERSARY])
    q_k = critic_w[0, 12:15]  # Q is linear: the one-hot part adds q_k to a common term
    d_logits = -p * (q_k - (p * q_k).sum(1, keepdims=True)) / 4
    d_logits += model.policy_regularization * 2 * logits / logits.size
    np.testing.assert_allclose(grad_w, d_logits.T @ o, rtol=1e-4, atol=1e-6)


def test_adversary_softmax_is_masked_to_allowed_subtasks():
    model = MADDPG(RoomsEnv(successors=NO_REPEAT), seed=0)
    observation = {"observation": np.zeros((3, 2), np.float32), "subtask": np.array([0, 1, 2])}
    probabilities = model.subtask_probabilities(observation)
    np.testing.assert_allclose(probabilities[np.arange(3), [0, 1, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(probabilities.sum(1), 1.0, rtol=1e-6)
    # Training samples only allowed subtasks: the env raises on a masked choice.
    model = MADDPG(RoomsEnv(successors=NO_REPEAT), seed=0, learning_starts=100, batch_size=32, train_freq=50)
    model.learn(600)
    buffer = model.replay_buffer.arrays
    size = model.replay_buffer.size
    chosen = buffer[f"{ADVERSARY}/action"][:size].argmax(1)
    current = buffer[f"{OPTIONS}/obs"][:size, 2:].argmax(1)  # the one copy of both players' observation
    assert np.all(chosen != current)
    np.testing.assert_array_equal(buffer[f"{ADVERSARY}/mask"][:size], NO_REPEAT[current].astype(np.float32))


def test_game_is_zero_sum_and_the_adversary_picks_the_next_subtask():
    game = RobustOptionsParallelEnv(RoomsEnv(initial_subtask="up"))
    observations, infos = game.reset(seed=0, options={"initial_state": [0.5, 4.4]})
    np.testing.assert_array_equal(observations[OPTIONS], observations[ADVERSARY])
    np.testing.assert_array_equal(observations[OPTIONS][2:], [0, 0, 1])  # one-hot of "up"
    # A step that does not complete "up": the adversary's action is ignored.
    _, rewards, _, _, _ = game.step({OPTIONS: np.array([0.0, 1.0]), ADVERSARY: 1})
    assert rewards[ADVERSARY] == -rewards[OPTIONS]
    # Straight up through the door completes "up"; the adversary's "left" is the next subtask.
    observations, rewards, terminations, _, infos = game.step({OPTIONS: np.array([1.0, 1.0]), ADVERSARY: 0})
    assert infos[OPTIONS]["subtask_completed"] and infos[OPTIONS]["next_subtask"] == 0
    assert rewards[ADVERSARY] == -rewards[OPTIONS] and rewards[OPTIONS] > 20  # the completion bonus
    np.testing.assert_array_equal(observations[ADVERSARY][2:], [1, 0, 0])
    assert not any(terminations.values())
    # The buffer stores the adversary's reward as minus the options'.
    model = MADDPG(RoomsEnv(), seed=1, learning_starts=10_000)
    model.learn(300)
    arrays, size = model.replay_buffer.arrays, model.replay_buffer.size
    np.testing.assert_array_equal(arrays[f"{ADVERSARY}/reward"][:size], -arrays[f"{OPTIONS}/reward"][:size])


def test_paper_settings_and_time_limit():
    model = MADDPG("RobustRooms-v0", seed=0)
    assert (model.learning_rate, model.batch_size, model.gamma, model.tau, model.net_arch) == (
        3e-4,
        256,
        0.95,
        0.01,
        [128, 128],
    )
    assert (model.policy_regularization, model.q_regularization, model.learning_starts, model.train_freq) == (
        1e-2,
        3e-3,
        2560,
        100,
    )
    assert model.env.multitask.subtask_time_limit is None and model.env.multitask.max_episode_steps == 150
    assert MADDPG("RobustRooms-v0", seed=0, subtask_time_limit=25).env.multitask.subtask_time_limit == 25


def test_same_seed_same_result_and_save_load(tmp_path):
    kwargs = dict(learning_starts=200, batch_size=64, train_freq=50, net_arch=[16, 16])
    first = MADDPG(RoomsEnv(), seed=5, **kwargs).learn(700)
    second = MADDPG(RoomsEnv(), seed=5, **kwargs).learn(700)
    for a, b in zip(first.actors.parameters(), second.actors.parameters(), strict=True):
        assert th.equal(a, b)
    assert first.episode_returns == second.episode_returns
    first.save(tmp_path / "maddpg")
    loaded = MADDPG.load(tmp_path / "maddpg.zip")  # no env
    observation = {"observation": np.array([[0.1, -0.6], [0.0, 0.2]], np.float32), "subtask": np.array([2, 0])}
    np.testing.assert_array_equal(loaded.predict(observation)[0], first.predict(observation)[0])
    assert loaded.num_timesteps == 700 and loaded.env is None
    np.testing.assert_array_equal(loaded.subtask_probabilities(observation), first.subtask_probabilities(observation))
    with pytest.raises(ValueError, match="no env"):
        loaded.learn(10)
    # With an env, training goes on exactly as the original does.
    resumed = MADDPG.load(tmp_path / "maddpg.zip", env=RoomsEnv())
    state = {k: v.clone() for k, v in first.actors.state_dict().items()}
    assert all(th.equal(state[k], v) for k, v in resumed.actors.state_dict().items())


def test_game_observation_is_stored_once_and_trains_as_two_copies():
    from robust_options.algos.baselines.maddpg import _ReplayBuffer

    kwargs = dict(learning_starts=200, batch_size=64, train_freq=50, net_arch=[16, 16])
    shared = MADDPG(RoomsEnv(), seed=3, **kwargs)
    buffer = shared.replay_buffer
    assert set(buffer.aliases) == {f"{ADVERSARY}/obs", f"{ADVERSARY}/next_obs"}
    copies = MADDPG(RoomsEnv(), seed=3, **kwargs)
    copies.replay_buffer = _ReplayBuffer(buffer.capacity, copies.agents)
    assert not copies.replay_buffer.aliases
    observation_bytes = {
        name: sum(a.nbytes for key, a in model.replay_buffer.arrays.items() if key.endswith("obs"))
        for name, model in (("shared", shared), ("copies", copies))
    }
    assert observation_bytes["shared"] * 2 == observation_bytes["copies"]
    shared.learn(600)
    copies.learn(600)
    for networks in ("actors", "critics"):
        for a, b in zip(getattr(shared, networks).parameters(), getattr(copies, networks).parameters(), strict=True):
            assert th.equal(a, b)
    batch = buffer.sample(8, np.random.default_rng(0))
    assert th.equal(batch[f"{OPTIONS}/obs"], batch[f"{ADVERSARY}/obs"])
    assert th.equal(batch[f"{OPTIONS}/next_obs"], batch[f"{ADVERSARY}/next_obs"])


def test_evaluate_scores_the_options():
    from robust_options.eval.evaluate import evaluate

    model = MADDPG("RobustRooms-v0", seed=0)
    result = evaluate(model, "RobustRooms-v0", adversary="random", length=2, n_episodes=4, progress_bar=False)
    assert result.n_episodes == 4 and 0.0 <= result.success_rate <= 1.0


def test_mpe_general_env_box_and_discrete():
    mpe2 = pytest.importorskip("mpe2")
    from mpe2 import simple_adversary_v3, simple_spread_v4

    del mpe2
    spread = MADDPG(
        simple_spread_v4.parallel_env(continuous_actions=True),
        seed=0,
        learning_starts=100,
        batch_size=32,
        net_arch=[16],
    )
    assert [a.kind for a in spread.agents] == ["box"] * 3
    spread.learn(200)
    adversary = MADDPG(simple_adversary_v3.parallel_env(), seed=0, learning_starts=100, batch_size=32, net_arch=[16])
    assert [a.kind for a in adversary.agents] == ["gumbel"] * 3
    adversary.learn(200)
    assert len(adversary.episode_returns) == 8  # 25-step episodes
    observations, _ = simple_adversary_v3.parallel_env().reset(seed=0)
    actions, _ = adversary.predict(observations)
    assert set(actions) == set(observations) and all(0 <= int(a) < 5 for a in actions.values())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(learning_rate=0.0), "learning_rate"),
        (dict(batch_size=0), "batch_size"),
        (dict(gamma=1.0), "gamma"),
        (dict(tau=0.0), "tau"),
        (dict(net_arch=[0]), "net_arch"),
        (dict(policy_regularization=-1.0), "policy_regularization"),
        (dict(discrete_policy="argmax"), "discrete_policy"),
        (dict(seed=-1), "seed"),
        (dict(subtask_time_limit=0), "subtask_time_limit"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MADDPG(RoomsEnv(), **kwargs)


def test_bad_env_and_actions_are_refused():
    with pytest.raises(TypeError, match="env must be"):
        MADDPG(42)
    game = RobustOptionsParallelEnv(RoomsEnv())
    game.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        game.step({OPTIONS: np.zeros(2)})
    with pytest.raises(TypeError, match="integer subtask"):
        game.step({OPTIONS: np.zeros(2), ADVERSARY: 0.5})
    with pytest.raises(ValueError, match="total_timesteps"):
        MADDPG(RoomsEnv(), seed=0).learn(0)


@pytest.mark.slow
def test_maddpg_learns_simple_spread():
    """Beats a random policy on simple_spread within a small budget (the full check: bench_maddpg_mpe.py)."""
    pytest.importorskip("mpe2")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_maddpg_mpe.py"
    spec = importlib.util.spec_from_file_location("bench_maddpg_mpe", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    run = bench.run_one("simple_spread_v4", 0, 30_000, 2_500, 50, 50)
    assert run["eval_trained"]["agent_0"] > run["eval_random"]["agent_0"]

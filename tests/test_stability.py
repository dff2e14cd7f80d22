"""ROSAC's stabilisers and training diagnostics (issue 28): each option against a hand or brute-force result."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger

import robust_options  # noqa: F401
from robust_options.algos import ROSAC
from robust_options.algos.rosac.rosac import TRAIN_STATISTICS
from robust_options.envs.core import return_bounds
from robust_options.envs.rooms import RoomsEnv
from test_rosac import K, hand_batch, small_rosac


class Capture(KVWriter):
    """Keeps every dump of an SB3 logger."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, object]] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.dumps.append(dict(key_values))


def captured_learn(model: ROSAC, steps: int) -> list[dict[str, object]]:
    capture = Capture()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    model.learn(steps, log_interval=1)
    return capture.dumps


def test_the_diagnostics_are_logged_per_subtask():
    model = small_rosac(learning_starts=50)
    dumps = captured_learn(model, 400)
    logged = {key for dump in dumps for key in dump}
    names = model.subtask_names
    for key in set(TRAIN_STATISTICS) - {"ent_coef_loss", "minimiser"}:  # a fixed ent_coef has no loss
        assert f"train/{key}" in logged, key
        assert {f"train/{key}/{name}" for name in names} <= logged, key
    # Completions happen in 400 random steps: the minimiser's shares are logged and sum to 1.
    shares = [dump for dump in dumps if f"train/minimiser/{names[0]}" in dump]
    assert shares
    for dump in shares:
        assert sum(float(dump[f"train/minimiser/{name}"]) for name in names) == pytest.approx(1.0)
    last = next(dump for dump in reversed(dumps) if "train/q_abs_max" in dump)
    # The averaged key of a max is the max over subtasks; of a mean, the mean.
    assert last["train/q_abs_max"] == pytest.approx(max(last[f"train/q_abs_max/{n}"] for n in names))
    assert last["train/td_error"] == pytest.approx(np.mean([last[f"train/td_error/{n}"] for n in names]))
    assert float(last["train/q_abs_max"]) >= float(last["train/q_abs_mean"]) > 0


def test_the_logged_entropy_is_the_sampled_policy_s_on_the_buffer():
    """The logged entropy of an actor that updates hardly move (a tiny step size) against a
    Monte-Carlo estimate of ``-log pi(a|s)`` on batches of the stored states."""
    model = small_rosac(learning_starts=50, learning_rate=1e-9)
    dumps = captured_learn(model, 60)
    last = next(dump for dump in reversed(dumps) if "train/entropy" in dump)
    buffer = model.replay_buffer
    with th.no_grad():
        observations = buffer.sample_subtasks(256).observations
        features = model.policy.features(observations)
        estimate = -th.stack([model.actor.action_log_prob(features)[1].mean(dim=1) for _ in range(50)]).mean(0)
    for k, name in enumerate(model.subtask_names):
        assert float(last[f"train/entropy/{name}"]) == pytest.approx(float(estimate[k]), abs=0.1), name


def test_the_diagnostics_change_no_number_of_training():
    """Logging reads what the update computes: the same seed gives the same weights with any logger."""
    quiet = small_rosac(learning_starts=50)  # the seed resets the global generators: build, then learn
    quiet.learn(300)
    logged = small_rosac(learning_starts=50)
    captured_learn(logged, 300)
    for key, value in quiet.policy.state_dict().items():
        assert th.equal(value, logged.policy.state_dict()[key]), key


def test_rooms_reward_bounds_and_the_return_bound():
    low, high = RoomsEnv.reward_bounds
    assert high == 0.0
    assert low == pytest.approx(-math.sqrt(12**2 + 7**2) / 10 - 25)
    # Rewards in [low, high + B] and gamma 0.99: the discounted sum lies in [low / 0.01, (high + B) / 0.01].
    assert return_bounds((low, high), 25.0, 0.99) == pytest.approx((low * 100, 2500.0))
    assert return_bounds((1.0, 2.0), 0.0, 0.5) == pytest.approx((0.0, 4.0))  # positive rewards: 0 is a return
    with pytest.raises(ValueError, match="reward_bounds"):
        return_bounds((1.0, -1.0), 0.0, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        return_bounds((-1.0, 0.0), 0.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-7, 7),
    y=st.floats(-7, 7),
    crashed=st.booleans(),
    subtask=st.integers(0, K - 1),
)
def test_rooms_rewards_stay_within_reward_bounds(x, y, crashed, subtask):
    """A move may end anywhere within one unit of the cell: its reward without the bonus lies in ``reward_bounds``."""
    functions = RoomsEnv().subtask_functions
    next_observation = np.array([[x, y]], dtype=np.float32) / 6.0
    reward = functions.reward(next_observation, None, next_observation, np.array([crashed]), np.array([subtask]))[0]
    if not crashed and functions.is_complete(next_observation, np.array([subtask]))[0]:
        reward -= functions.completion_bonus
    low, high = RoomsEnv.reward_bounds
    assert low - 1e-6 <= reward <= high


def test_target_clip_bounds_the_target_on_a_fixed_batch():
    unclipped, clipped = small_rosac(), small_rosac(target_clip=(-0.3, 0.2))
    clipped.policy.load_state_dict(unclipped.policy.state_dict())
    batch, ent = hand_batch(), th.tensor([0.1, 0.2, 0.3])
    targets = []
    for model in (unclipped, clipped):
        th.manual_seed(0)  # the same sampled actions a~
        targets.append(model.robust_target(batch, ent))
    assert (targets[0] < -0.3).any() and (targets[0] > 0.2).any()  # the clip has work to do
    assert th.equal(targets[1], targets[0].clamp(-0.3, 0.2))
    # True: the return bound the env's reward_bounds, bonus and gamma imply.
    auto = small_rosac(target_clip=True)
    assert auto.target_bounds == pytest.approx(return_bounds(RoomsEnv.reward_bounds, 25.0, 0.99))


@pytest.mark.parametrize("value", ["yes", (1.0,), (2.0, 1.0), (0.0, math.inf), 3])
def test_target_clip_refuses_malformed_bounds(value):
    with pytest.raises(ValueError, match="target_clip"):
        small_rosac(target_clip=value)


def test_options_reading_reward_bounds_need_an_env_declaring_them(monkeypatch):
    monkeypatch.setattr(RoomsEnv, "reward_bounds", None)
    with pytest.raises(ValueError, match=r"target_clip=True .* reward_bounds"):
        small_rosac(target_clip=True)
    with pytest.raises(ValueError, match='subtask_timeouts="fail" needs an env that declares reward_bounds'):
        small_rosac(subtask_timeouts="fail")


def test_gradient_clipping_per_subtask_against_brute_force():
    model = small_rosac(max_grad_norm=0.5)
    params = list(model.critic.parameters())
    generator = th.Generator().manual_seed(0)
    for param in params:
        param.grad = th.randn(param.shape, generator=generator) * th.tensor([0.01, 1.0, 5.0, 0.01, 1.0, 5.0]).view(
            -1, *([1] * (param.dim() - 1))
        )
    # Stack c * K + k is critic c of subtask k: subtask k's norm covers both critics' stacks.
    brute = th.stack(
        [th.sqrt(sum((param.grad[[k, k + K]] ** 2).sum() for param in params)) for k in range(K)]  # type: ignore[misc]
    )
    norms = model._clip_gradients(params)
    assert th.allclose(norms, brute)
    after = th.stack([th.sqrt(sum((param.grad[[k, k + K]] ** 2).sum() for param in params)) for k in range(K)])  # type: ignore[misc]
    assert th.allclose(after, th.minimum(brute, th.tensor(0.5)), rtol=1e-4)
    assert brute[0] < 0.5  # a small gradient is left alone


def test_gradient_clipping_trains_and_refuses_non_positive_norms():
    model = small_rosac(max_grad_norm=1.0, learning_starts=50)
    dumps = captured_learn(model, 200)
    assert any("train/critic_grad_norm" in dump for dump in dumps)
    with pytest.raises(ValueError, match="max_grad_norm"):
        small_rosac(max_grad_norm=0.0)


def test_critic_layer_norm_normalises_every_hidden_layer():
    model = small_rosac(policy_kwargs=dict(net_arch=[16, 16], critic_layer_norm=True))
    critic = model.critic
    features, actions = th.randn(K, 5, 2), th.rand(K, 5, 2) * 2 - 1
    x = th.cat([features, actions], dim=-1).repeat(2, 1, 1)
    layers = [m for m in critic.q_networks.net if hasattr(m, "weight") and m.weight is not None]
    for layer in layers[:-1]:
        x = th.relu(th.nn.functional.layer_norm(th.baddbmm(layer.bias, x, layer.weight), (layer.out_features,)))
    last = layers[-1]
    expected = th.baddbmm(last.bias, x, last.weight).view(2, K, 5)
    assert th.allclose(critic(features, actions), expected, atol=1e-5)
    # Bounded whatever the input: |Q| <= sqrt(width) ||w_last|| + |b_last| (normalised features have norm sqrt(width)).
    huge = critic(features * 1e6, actions).abs()
    bound = math.sqrt(16) * last.weight.norm(dim=(1, 2)) + last.bias.abs().view(-1)
    assert (huge.view(-1, 5) <= bound.view(-1, 1) + 1e-4).all()
    assert model.critic_target.q_networks.net[1].__class__ is th.nn.LayerNorm  # the target too
    assert not any(isinstance(m, th.nn.LayerNorm) for m in model.actor.modules())


def test_critic_weight_decay_is_decoupled():
    model = small_rosac(policy_kwargs=dict(net_arch=[16, 16], critic_weight_decay=0.1))
    optimizer = model.critic.optimizer
    assert isinstance(optimizer, th.optim.AdamW) and optimizer.param_groups[0]["weight_decay"] == 0.1
    assert type(model.actor.optimizer) is th.optim.Adam  # the actors are not decayed
    before = [param.detach().clone() for param in model.critic.parameters()]
    for param in model.critic.parameters():
        param.grad = th.zeros_like(param)
    optimizer.step()  # zero gradient: only the decay moves the weights
    lr = optimizer.param_groups[0]["lr"]
    for old, param in zip(before, model.critic.parameters()):
        assert th.allclose(param, old * (1 - lr * 0.1))


def test_target_actor_is_polyak_averaged_and_values_jumps():
    model = small_rosac(learning_starts=50, policy_kwargs=dict(net_arch=[16, 16], target_actor=True))
    policy = model.policy
    assert policy.actor_target is not None and policy.value_actor is policy.actor_target
    for key, value in policy.actor_target.state_dict().items():
        assert th.equal(value, policy.actor.state_dict()[key])  # starts as a copy
    model.learn(60)  # learning starts: some updates
    target_before = {k: v.clone() for k, v in policy.actor_target.state_dict().items()}
    model.train(gradient_steps=1, batch_size=model.batch_size)
    for key, value in policy.actor_target.state_dict().items():
        expected = (1 - model.tau) * target_before[key] + model.tau * policy.actor.state_dict()[key]
        assert th.allclose(value, expected, atol=1e-6), key
    # The adversary's values and the jump values come from the averaged actor.
    candidates = np.random.default_rng(0).uniform(-0.5, 0.5, (K, 2)).astype(np.float32)
    ent = model.ent_coef_values()
    values = policy.candidate_values(candidates, ent, generator=th.Generator().manual_seed(1))
    features = policy.features(th.as_tensor(candidates)[None]).transpose(0, 1)
    with th.no_grad():
        expected = policy.soft_value(
            features, ent, generator=th.Generator().manual_seed(1), actor=policy.actor_target
        ).T[0]
    assert np.allclose(values, expected.numpy())


def probe_batch() -> tuple[dict[str, np.ndarray], dict[str, th.Tensor]]:
    """Six observations over the subtasks, as numpy (for ``predict``) and as tensors (for the actors)."""
    rng = np.random.default_rng(0)
    batch = {"observation": rng.uniform(-0.5, 0.5, (6, 2)).astype(np.float32), "subtask": np.arange(6) % K}
    return batch, {key: th.as_tensor(value) for key, value in batch.items()}


def test_deterministic_actions_can_come_from_the_averaged_actor(tmp_path):
    with pytest.raises(ValueError, match="deterministic_target_actor"):
        small_rosac(policy_kwargs=dict(net_arch=[16, 16], deterministic_target_actor=True))
    model = small_rosac(
        learning_starts=50, policy_kwargs=dict(net_arch=[16, 16], target_actor=True, deterministic_target_actor=True)
    )
    model.learn(120)
    policy = model.policy
    batch, obs = probe_batch()
    with th.no_grad():
        averaged = policy.actor_target._predict(obs, deterministic=True).numpy()
        online = policy.actor._predict(obs, deterministic=True).numpy()
    assert not np.allclose(averaged, online)  # 70 updates apart: the two actors differ
    for observation in (batch, {key: value[0] for key, value in batch.items()}):  # fast and SB3 paths
        actions, _ = model.predict(observation, deterministic=True)
        assert np.allclose(actions.reshape(-1, 2), averaged[: len(actions.reshape(-1, 2))], atol=1e-6)
    # Sampled actions, exploration's, stay with the online actor: the same draws as the online actor's.
    th.manual_seed(3)
    sampled, _ = model.predict(batch, deterministic=False)
    th.manual_seed(3)
    with th.no_grad():
        expected = policy.actor._predict(obs, deterministic=False).numpy()
    assert np.allclose(sampled, expected, atol=1e-6)
    model.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip")
    assert loaded.policy.deterministic_target_actor
    assert np.allclose(loaded.predict(batch, deterministic=True)[0], averaged, atol=1e-6)


def test_a_slower_actor_average_can_act_without_changing_training(tmp_path):
    with pytest.raises(ValueError, match="acting_actor_tau"):
        small_rosac(policy_kwargs=dict(net_arch=[16, 16], acting_actor_tau=0.0))
    with pytest.raises(ValueError, match="acting_actor_tau"):
        small_rosac(
            policy_kwargs=dict(
                net_arch=[16, 16], target_actor=True, deterministic_target_actor=True, acting_actor_tau=0.001
            )
        )
    kwargs = dict(learning_starts=50, policy_kwargs=dict(net_arch=[16, 16], target_actor=True))
    plain = small_rosac(**kwargs)
    plain.learn(150)
    slow = small_rosac(**{**kwargs, "policy_kwargs": {**kwargs["policy_kwargs"], "acting_actor_tau": 0.01}})
    slow.learn(150)
    # The extra average is a copy that only acts deterministically: training is draw for draw the same.
    for key, value in plain.policy.state_dict().items():
        assert th.equal(value, slow.policy.state_dict()[key]), key
    policy = slow.policy
    assert policy.actor_acting is not None
    batch, obs = probe_batch()
    with th.no_grad():
        acting = policy.actor_acting._predict(obs, deterministic=True).numpy()
        averaged = policy.actor_target._predict(obs, deterministic=True).numpy()
    assert not np.allclose(acting, averaged)  # tau 0.01 against 0.005 over 100 updates: apart
    assert np.allclose(slow.predict(batch, deterministic=True)[0], acting, atol=1e-6)
    # With rate 1 the average is the online actor after every update.
    fast = small_rosac(learning_starts=50, policy_kwargs=dict(net_arch=[16, 16], acting_actor_tau=1.0))
    fast.learn(120)
    for online, average in zip(fast.policy.actor.parameters(), fast.policy.actor_acting.parameters()):
        assert th.equal(online, average)
    slow.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip")
    assert loaded.policy.acting_actor_tau == 0.01
    assert np.allclose(loaded.predict(batch, deterministic=True)[0], acting, atol=1e-6)


class ActionLog(BaseCallback):
    """Per env step: whether each env acted as ``predict(deterministic=True)`` would, and the episode ends."""

    def __init__(self) -> None:
        super().__init__()
        self.deterministic: list[np.ndarray] = []
        self.dones: list[np.ndarray] = []
        self.after_warm_up: list[np.ndarray] = []

    def _on_step(self) -> bool:
        # Called before the new observation replaces _last_obs: the observation the action was taken in.
        expected, _ = self.model.predict(self.model._last_obs, deterministic=True)
        self.deterministic.append(np.all(np.isclose(self.locals["actions"], expected, atol=1e-6), axis=1))
        self.dones.append(np.asarray(self.locals["dones"], dtype=bool))
        model = self.model
        if model.update_schedule == "per_subtask":  # each subtask warms up on its own rows
            subtask = np.asarray(model._last_obs["subtask"]).reshape(-1)
            self.after_warm_up.append(model.replay_buffer.rows_collected()[subtask] >= model.learning_starts)
        else:  # num_timesteps already counts this step
            self.after_warm_up.append(np.full(len(expected), model.num_timesteps > model.learning_starts))
        return True


def episodes_acting_deterministically(log: ActionLog) -> list[float]:
    """The share of each finished episode's post-warm-up steps acted deterministically, per env."""
    shares, current = [], [[] for _ in log.dones[0]]
    for deterministic, dones, warm in zip(log.deterministic, log.dones, log.after_warm_up):
        for env, (flag, done) in enumerate(zip(deterministic, dones)):
            if warm[env]:
                current[env].append(bool(flag))
            if done:
                if current[env]:
                    shares.append(float(np.mean(current[env])))
                current[env] = []
    return shares


@pytest.mark.parametrize("update_schedule", ["every_step", "per_subtask"])
def test_deterministic_rollouts_act_whole_episodes_deterministically(update_schedule):
    env = make_vec_env("RobustRooms-v0", n_envs=2, seed=0)
    log = ActionLog()
    small_rosac(env, learning_starts=100, deterministic_rollouts=0.5, update_schedule=update_schedule).learn(
        3000, callback=log
    )
    shares = episodes_acting_deterministically(log)
    # Each episode is acted one way throughout, and both ways occur.
    assert set(shares) == {0.0, 1.0}, shares
    assert 0.2 < np.mean(shares) < 0.8
    # The warm-up acts at random in every episode.
    warm_up = [flags[~warm] for flags, warm in zip(log.deterministic, log.after_warm_up)]
    assert not np.any(np.concatenate(warm_up))
    sampled = ActionLog()
    small_rosac(env, learning_starts=100).learn(1000, callback=sampled)
    assert set(episodes_acting_deterministically(sampled)) == {0.0}


def test_deterministic_rollouts_default_off_and_refuse_non_probabilities():
    assert small_rosac().deterministic_rollouts == 0.0
    with pytest.raises(ValueError, match="deterministic_rollouts"):
        small_rosac(deterministic_rollouts=1.5)
    with pytest.raises(ValueError, match="mean_action_weight"):
        small_rosac(mean_action_weight=-1.0)


def test_mean_action_weight_adds_the_critics_value_of_the_squashed_mean_to_the_actor_loss(monkeypatch):
    """Two models in one state take one update on one batch with the same draws: their actor losses
    differ by ``lambda`` times the batch mean of min_i Q_i(s, tanh(mu(s))), by hand."""
    weight = 0.7
    losses, batches = {}, []
    for name, lam in (("plain", 0.0), ("weighted", weight)):
        model = small_rosac(learning_starts=60, mean_action_weight=lam)
        model.learn(60)  # the warm-up only: the same buffer and weights in both
        th.manual_seed(5)
        np.random.seed(5)  # noqa: NPY002 - the buffer samples from the global generator
        actor_before = copy.deepcopy(model.actor)
        sample = model.replay_buffer.sample_subtasks
        monkeypatch.setattr(
            model.replay_buffer, "sample_subtasks", lambda n, s=sample: batches.append(s(n)) or batches[-1]
        )
        captured: dict[str, list[th.Tensor]] = {}
        monkeypatch.setattr(model, "_log_train_stats", lambda stats, into=captured: into.update(stats))
        model.train(gradient_steps=1, batch_size=model.batch_size)
        losses[name] = captured["actor_loss"][0]
        if lam:
            with th.no_grad():
                features = model.policy.features(batches[-1].observations)
                mean_actions = th.tanh(actor_before.distribution(features)[0])
                q_mean = model.critic(features, mean_actions).min(dim=0).values.mean(dim=1)
    for field in ("observations", "actions", "rewards"):
        first, second = (getattr(batch, field) for batch in batches)
        if isinstance(first, dict):
            assert all(th.equal(first[key], second[key]) for key in first)
        else:
            assert th.equal(first, second)
    assert th.allclose(losses["weighted"], losses["plain"] - weight * q_mean, atol=1e-5)
    assert not th.allclose(q_mean, th.zeros_like(q_mean))


def test_stabilisers_survive_save_and_load(tmp_path):
    model = small_rosac(
        target_clip=True,
        max_grad_norm=5.0,
        policy_kwargs=dict(net_arch=[16, 16], critic_layer_norm=True, critic_weight_decay=0.01, target_actor=True),
    )
    model.learn(120)
    model.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip", env=model.get_env())
    assert loaded.max_grad_norm == 5.0 and loaded.target_bounds == pytest.approx(model.target_bounds)
    assert loaded.policy.critic_layer_norm and loaded.policy.target_actor
    assert isinstance(loaded.critic.optimizer, th.optim.AdamW)
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[key]), key
    loaded.learn(50)


def test_subtask_timeouts_are_flagged_stored_and_optionally_terminal():
    """A stall until the subtask's time limit: flagged by the env, stored for its own subtask only, no bootstrap."""
    env = RoomsEnv(subtask_time_limit=3, initial_subtask="left")
    env.reset(seed=0)
    infos = [env.step(np.zeros(2, dtype=np.float32))[4] for _ in range(3)]
    assert [info.get("subtask_timed_out", False) for info in infos] == [False, False, True]

    model = small_rosac(env=RoomsEnv(subtask_time_limit=3, initial_subtask="left"), learning_starts=10)
    model.learn(12)  # 12 random moves: some subtask runs out of its 3 steps
    buffer = model.replay_buffer
    size = buffer.size()
    assert buffer.subtask_timeouts[:size].any()
    assert not (buffer.subtask_timeouts[:size] & buffer.terminals[:size]).any()  # a truncation, not a termination
    rows = np.flatnonzero(buffer.subtask_timeouts[:size])
    batch = buffer.batch_from_rows(np.repeat(rows[:1], K).reshape(K, 1))  # the same row for every subtask
    own = int(buffer.subtasks[rows[0]])
    assert batch.subtask_timeouts is not None
    assert batch.subtask_timeouts[:, 0].tolist() == [float(k == own) for k in range(K)]
    assert batch.terminals.sum() == 0
    # "terminal": that block's target is its reward alone; the other blocks (and "bootstrap") bootstrap.
    ent = model.ent_coef_values()
    th.manual_seed(0)  # the same sampled actions a~ for every variant
    bootstrap = model.robust_target(batch, ent)
    model.subtask_timeouts = "terminal"
    th.manual_seed(0)
    terminal = model.robust_target(batch, ent)
    assert terminal[own, 0] == batch.rewards[own, 0]
    assert bootstrap[own, 0] != batch.rewards[own, 0]
    # "fail": valued as the worst step the env declares (on Rooms, a crash at the farthest point).
    model.subtask_timeouts, model.failure_reward = "fail", RoomsEnv.reward_bounds[0]
    th.manual_seed(0)
    fail = model.robust_target(batch, ent)
    assert fail[own, 0] == pytest.approx(RoomsEnv.reward_bounds[0])
    others = [k for k in range(K) if k != own]
    assert th.equal(fail[others], terminal[others]) and th.equal(fail[others], bootstrap[others])
    assert small_rosac(subtask_timeouts="fail").failure_reward == RoomsEnv.reward_bounds[0]
    # "pessimistic": min(V(s'), 0) bootstrapped, so r + gamma min(V, 0), against the bootstrap's r + gamma V.
    model.subtask_timeouts, model.failure_reward = "pessimistic", None
    th.manual_seed(0)
    pessimistic = model.robust_target(batch, ent)
    next_v = (bootstrap[own, 0] - batch.rewards[own, 0]) / model.gamma
    assert pessimistic[own, 0] == pytest.approx((batch.rewards[own, 0] + model.gamma * next_v.clamp(max=0)).item())
    assert th.equal(pessimistic[others], bootstrap[others])
    for value in (-3.0, 5.0):  # a negative next value is kept, a positive one forfeited
        model.policy.soft_value = lambda features, ent_coef, v=value, **kw: th.full(features.shape[:2], v)
        expected = batch.rewards[own, 0] + model.gamma * min(value, 0.0)
        assert model.robust_target(batch, ent)[own, 0] == pytest.approx(expected.item())
    with pytest.raises(ValueError, match="subtask_timeouts"):
        small_rosac(subtask_timeouts="ignore")


@pytest.mark.parametrize("action", ["throttle_steering", "steering"])
def test_f110_rewards_stay_within_reward_bounds(action):
    """Random driving from random starts, full throttle included: each step's reward without the bonus in bounds."""
    from robust_options.envs.f110 import F110Env

    env = F110Env(action=action)
    low, high = F110Env.reward_bounds
    assert low == -100.0 and high == pytest.approx(-3 + 10 * math.sqrt(2) * 0.52)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    env.action_space.seed(0)
    rewards = []
    for _ in range(400):
        act = env.action_space.sample()
        if action == "throttle_steering" and rng.random() < 0.5:  # full throttle half the time
            act[0] = 1.0
        _, reward, terminated, truncated, info = env.step(act)
        rewards.append(reward - (env.completion_bonus if info["subtask_completed"] else 0.0))
        if terminated or truncated:
            env.reset()
    assert low <= min(rewards) and max(rewards) <= high
    assert max(rewards) > 0  # the bound is not vacuous: fast progress does pay

"""ROSAC: the robust target against brute force, relabelling, the exploration adversary, SB3 API."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import robust_options  # noqa: F401
from robust_options.algos import PAPER_HYPERPARAMETERS, ROSAC, EpsilonGreedyAdversary, MultiTaskBatch, ROSAC_a
from robust_options.algos.common.schedules import schedule_from_data
from robust_options.algos.rosac.policies import MultiTaskPolicy
from robust_options.envs import AdversaryContext
from robust_options.envs.rooms import RoomsEnv

K = 3


def small_rosac(env="RobustRooms-v0", **kwargs) -> ROSAC:
    options = dict(learning_starts=100, batch_size=16, seed=0, policy_kwargs=dict(net_arch=[16, 16]))
    options.update(kwargs)
    return ROSAC("MultiTaskPolicy", env, **options)


def is_linear(layer: th.nn.Module) -> bool:
    """A stacked linear layer (a parameter-free LayerNorm, Rooms' default in the critics, has no weight)."""
    return getattr(layer, "weight", None) is not None


def hand_batch() -> MultiTaskBatch:
    """K = 3 subtasks x B = 4 rows: completing and non-completing rows, masked successors, terminals."""
    rng = np.random.default_rng(0)
    b = 4
    completed = np.array([[False, True, False, True], [False, False, False, False], [True, False, False, True]])
    terminals = np.array([[0, 0, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0]], dtype=np.float32)
    m = int(completed.sum())
    allowed = np.array([[True, True, True], [False, True, True], [True, False, False], [True, True, False]])
    return MultiTaskBatch(
        observations=th.as_tensor(rng.uniform(-0.5, 0.5, (K, b, 2)), dtype=th.float32),
        actions=th.as_tensor(rng.uniform(-1, 1, (K, b, 2)), dtype=th.float32),
        rewards=th.as_tensor(rng.normal(size=(K, b)), dtype=th.float32),
        next_observations=th.as_tensor(rng.uniform(-0.5, 0.5, (K, b, 2)), dtype=th.float32),
        terminals=th.as_tensor(terminals),
        completed=th.as_tensor(completed),
        completed_index=th.as_tensor(np.flatnonzero(completed.reshape(-1))),
        candidate_observations=th.as_tensor(rng.uniform(-0.5, 0.5, (m, K, 2)), dtype=th.float32),
        candidate_allowed=th.as_tensor(allowed),
        weights=th.ones(K),
    )


def known_value(features: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
    """A deterministic stand-in for V~ that depends on the subtask (stack) and the features."""
    k = th.arange(features.shape[0], dtype=features.dtype).view(-1, 1)
    return (k + 1.0) * features[..., 0] - 2.0 * features[..., 1] + k - ent_coef.view(-1, 1)


def test_robust_target_matches_brute_force(monkeypatch):
    model = small_rosac()
    batch = hand_batch()
    ent = th.tensor([0.1, 0.2, 0.3])
    monkeypatch.setattr(model.policy, "soft_value", lambda features, ent_coef, **kw: known_value(features, ent_coef))
    target = model.robust_target(batch, ent).numpy()

    def v(obs, subtask):  # V~(o, k) of one observation
        return known_value(th.as_tensor(obs).view(1, 1, 2).expand(K, 1, 2), ent)[subtask, 0].item()

    completed = batch.completed.numpy()
    expected = np.zeros((K, 4))
    m = 0
    for k in range(K):
        for b in range(4):
            if completed[k, b]:
                allowed = batch.candidate_allowed[m].numpy()
                options = [v(batch.candidate_observations[m, j].numpy(), j) for j in range(K) if allowed[j]]
                next_v = min(options)
                m += 1
            else:
                next_v = v(batch.next_observations[k, b].numpy(), k)
            expected[k, b] = batch.rewards[k, b] + 0.99 * (1 - batch.terminals[k, b]) * next_v
    np.testing.assert_allclose(target, expected, rtol=1e-5, atol=1e-5)
    # The min picks the worst allowed subtask: for the last completing row, subtasks 0 and 1 are allowed.
    cand = batch.candidate_observations[-1].numpy()
    worst = min(v(cand[0], 0), v(cand[1], 1))
    assert target[2, 3] == pytest.approx(batch.rewards[2, 3].item() + 0.99 * worst, abs=1e-5)


def test_masked_subtasks_never_enter_the_min(monkeypatch):
    model = small_rosac()
    batch = hand_batch()
    ent = th.zeros(K)
    monkeypatch.setattr(model.policy, "soft_value", lambda features, ent_coef, **kw: known_value(features, ent_coef))
    base = model.robust_target(batch, ent)
    # Make every disallowed candidate's observation hugely attractive to the min: nothing may change.
    tampered = batch.candidate_observations.clone()
    tampered[~batch.candidate_allowed] = -1e3
    batch.candidate_observations = tampered
    th.testing.assert_close(model.robust_target(batch, ent), base)


def test_non_completing_rows_equal_plain_sac_target():
    model = small_rosac()
    batch = hand_batch()
    batch.completed[:] = False
    batch.completed_index = th.zeros(0, dtype=th.long)
    ent = th.tensor([0.05, 0.1, 0.2])
    th.manual_seed(3)
    target = model.robust_target(batch, ent)
    # SAC's target, by hand, with the same noise: r + gamma (1 - d) (min_i Q_targ_i(s', a~) - alpha log pi(a~|s')).
    th.manual_seed(3)
    policy = model.policy
    with th.no_grad():
        actions, log_prob = policy.actor.action_log_prob(batch.next_observations)
        q = policy.critic_target(batch.next_observations, actions)
        expected = batch.rewards + 0.99 * (1 - batch.terminals) * (th.minimum(q[0], q[1]) - ent.view(-1, 1) * log_prob)
    th.testing.assert_close(target, expected)


def test_soft_value_is_min_q_minus_entropy_per_subtask_network():
    policy = small_rosac().policy
    features = th.randn(K, 5, 2)
    ent = th.tensor([0.1, 0.2, 0.3])
    th.manual_seed(1)
    value = policy.soft_value(features, ent)
    th.manual_seed(1)
    noise = th.randn(K, 5, 2)
    for k in range(K):
        # Subtask k's actor and critics alone, rebuilt from the stacked weights.
        latent = features[k]
        for layer in policy.actor.latent.net:
            latent = latent @ layer.weight[k] + layer.bias[k] if is_linear(layer) else layer(latent)
        mean = latent @ policy.actor.mu.weight[k] + policy.actor.mu.bias[k]
        log_std = (latent @ policy.actor.log_std.weight[k] + policy.actor.log_std.bias[k]).clamp(-20, 2)
        gaussian = mean + log_std.exp() * noise[k]
        dist = th.distributions.Normal(mean, log_std.exp())
        log_prob = dist.log_prob(gaussian).sum(-1) - th.log(1 - th.tanh(gaussian) ** 2 + 1e-12).sum(-1)
        action = th.tanh(gaussian)
        qs = []
        for c in range(2):
            stack = c * K + k
            x = th.cat([features[k], action], -1)
            for layer in policy.critic_target.q_networks.net:
                x = x @ layer.weight[stack] + layer.bias[stack] if is_linear(layer) else layer(x)
            qs.append(x[:, 0])
        expected = th.minimum(qs[0], qs[1]) - ent[k] * log_prob
        th.testing.assert_close(value[k], expected, rtol=1e-4, atol=1e-4)


# ----------------------------------------------------------------------------- relabelling
def only_subtask_zero_env():
    successors = np.array([[True, False, False], [True, True, True], [True, True, True]])
    return RoomsEnv(initial_subtask=0, successors=successors)


def parameter_slices(model: ROSAC, subtask: int) -> list[th.Tensor]:
    critic = [p[subtask].clone() for p in model.critic.parameters()]  # stack index = critic 0's subtask
    actor = [p[subtask].clone() for p in model.actor.parameters()]
    return critic + actor


def fill_buffer(model: ROSAC, steps: int) -> None:
    model.learning_starts = 10**9  # collect only, no training
    model.learn(steps)


def test_without_relabelling_other_subtasks_are_untouched():
    model = small_rosac(only_subtask_zero_env(), relabel=False)
    fill_buffer(model, 200)
    assert set(model.replay_buffer.subtasks[: model.replay_buffer.size()]) == {0}
    assert model.replay_buffer.rows_available().tolist() == [200, 0, 0]
    before = [parameter_slices(model, k) for k in range(K)]
    model.train(gradient_steps=3, batch_size=16)
    after = [parameter_slices(model, k) for k in range(K)]
    assert any(not th.equal(a, b) for a, b in zip(before[0], after[0]))
    for k in (1, 2):
        assert all(th.equal(a, b) for a, b in zip(before[k], after[k]))


def test_with_relabelling_every_subtask_s_critic_moves():
    model = small_rosac(only_subtask_zero_env())
    assert model.replay_buffer.relabel
    fill_buffer(model, 200)
    assert (model.replay_buffer.rows_available() > 150).all()
    before = [parameter_slices(model, k) for k in range(K)]
    model.train(gradient_steps=3, batch_size=16)
    after = [parameter_slices(model, k) for k in range(K)]
    for k in range(K):
        assert any(not th.equal(a, b) for a, b in zip(before[k], after[k]))


def test_relabel_true_without_subtask_functions_raises():
    class NoFunctions(RoomsEnv):
        @property
        def subtask_functions(self):
            return None

    with pytest.raises(ValueError, match="no subtask_functions"):
        small_rosac(NoFunctions(), relabel=True)
    assert not small_rosac(NoFunctions()).replay_buffer.relabel  # "auto" falls back


# ----------------------------------------------------------------------------- exploration adversary
class StubValues:
    def __init__(self, values):
        self.values = np.asarray(values, dtype=np.float64)

    def candidate_values(self, candidates, generator):
        return self.values


def context(allowed, seed=0):
    return AdversaryContext(0, np.asarray(allowed), np.zeros((K, 2), np.float32), (0,), np.random.default_rng(seed))


def test_epsilon_zero_always_picks_the_allowed_argmin():
    adversary = EpsilonGreedyAdversary(StubValues([3.0, -1.0, 0.5]), epsilon=0.0)
    ctx = context([True, True, True])
    assert {adversary.choose(ctx) for _ in range(200)} == {1}
    ctx = context([True, False, True])
    assert {adversary.choose(ctx) for _ in range(200)} == {2}


def test_epsilon_one_is_uniform_over_allowed():
    adversary = EpsilonGreedyAdversary(StubValues([3.0, -1.0, 0.5]), epsilon=1.0)
    ctx = context([True, False, True], seed=1)
    counts = np.bincount([adversary.choose(ctx) for _ in range(4000)], minlength=K)
    assert counts[1] == 0
    assert abs(counts[0] - 2000) < 150 and abs(counts[2] - 2000) < 150


def test_intermediate_epsilon_mixes():
    adversary = EpsilonGreedyAdversary(StubValues([3.0, -1.0, 0.5]), epsilon=0.3)
    ctx = context([True, True, True], seed=2)
    counts = np.bincount([adversary.choose(ctx) for _ in range(6000)], minlength=K)
    # P(argmin) = 0.7 + 0.3 / 3 = 0.8; each other 0.1.
    assert abs(counts[1] / 6000 - 0.8) < 0.03 and abs(counts[0] / 6000 - 0.1) < 0.02


def test_live_adversary_uses_the_model_values_and_is_seeded_by_the_env():
    model = small_rosac()
    adversary = model.exploration_adversary()
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    candidates = np.array([[0.1, -0.7], [0.0, -0.75], [-0.1, -0.7]], np.float32)
    choices = []
    for rng in (rng_a, rng_b):
        ctx = AdversaryContext(2, np.ones(K, bool), candidates, (2,), rng)
        choices.append([adversary.choose(ctx) for _ in range(20)])
    assert choices[0] == choices[1]
    # epsilon 0 gives the argmin of the model's own (sampled) values.
    greedy = EpsilonGreedyAdversary(adversary.values, epsilon=0.0)
    ctx = AdversaryContext(2, np.ones(K, bool), candidates, (2,), np.random.default_rng(0))
    gen_rng = np.random.default_rng(0)
    gen_rng.random()  # the greedy adversary's first draw is the epsilon test
    generator = th.Generator().manual_seed(int(gen_rng.integers(2**63 - 1)))
    values = model.policy.candidate_values(candidates, model.ent_coef_values(), generator)
    assert greedy.choose(ctx) == int(np.argmin(values))


def test_training_installs_the_exploration_adversary():
    model = small_rosac()
    model.learn(50)
    installed = model.get_env().get_attr("adversary")[0]
    assert isinstance(installed, EpsilonGreedyAdversary) and installed.epsilon == 0.15
    ablation = ROSAC_a(
        "MultiTaskPolicy", "RobustRooms-v0", learning_starts=10, batch_size=8, policy_kwargs=dict(net_arch=[8])
    )
    ablation.learn(20)
    assert ablation.adversary_epsilon == 1.0
    assert ablation.get_env().get_attr("adversary")[0].epsilon == 1.0


def test_an_entropy_schedule_sets_every_subtask_s_weight_from_learn_s_progress_and_survives_save_load(tmp_path):
    schedule = {"schedule": "linear", "start": 0.05, "end": 0.005, "end_fraction": 0.5}
    model = ROSAC(
        "MultiTaskPolicy",
        "RobustRooms-v0",
        seed=0,
        learning_starts=10,
        batch_size=8,
        ent_coef=schedule,
        policy_kwargs=dict(net_arch=[8]),
    )
    th.testing.assert_close(model.ent_coef_values(), th.full((3,), 0.05))
    seen = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            seen.append((self.model._current_progress_remaining, float(self.model.ent_coef_values()[0])))
            return True

    model.learn(100, callback=Record())
    # at each step the weight is SB3's LinearSchedule at the progress the last update ran at
    for progress, weight in seen[12:]:
        assert weight == pytest.approx(max(0.005, 0.05 - 0.045 * (1 - progress) / 0.5), rel=1e-5)
    assert len({weight for _, weight in seen}) > 40
    assert float(model.ent_coef_values()[0]) == pytest.approx(0.005)
    model.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip")
    assert loaded.ent_coef == schedule and loaded._ent_coef_schedule(1.0) == pytest.approx(0.05)
    th.testing.assert_close(loaded.ent_coef_values(), model.ent_coef_values())
    with pytest.raises(ValueError, match="ent_coef as a schedule"):
        ROSAC("MultiTaskPolicy", "RobustRooms-v0", ent_coef={"schedule": "cosine"})


# ----------------------------------------------------------------------------- SB3 API
def test_library_defaults_for_rooms_are_the_paper_s_with_the_stability_study_s_departures():
    model = ROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"))
    # The paper's (Section 5): hidden sizes, entropy weight, warm-up, tau, gamma.
    assert model.learning_starts == 10_000 and model.policy_kwargs["net_arch"] == [64, 64]
    th.testing.assert_close(model.ent_coef_values(), th.full((3,), 0.05))
    assert model.tau == 0.005 and model.gamma == 0.99
    assert model.policy.actor.latent.net[0].weight.shape == (3, 2, 64)
    # The study's (docs/rosac.md, Stability): batch 256 per subtask, lr 1e-2 to 1e-3 over the first
    # half of learn's steps, timeouts min(V, 0), LayerNorm, the averaged actor for jumps and acting.
    assert model.batch_size == 256 and model.subtask_timeouts == "pessimistic"
    assert [model.lr_schedule(p) for p in (1.0, 0.75, 0.5, 0.0)] == pytest.approx([1e-2, 5.5e-3, 1e-3, 1e-3])
    assert model.policy.critic_layer_norm and model.policy.target_actor and model.policy.deterministic_target_actor
    # The paper's own values stay in PAPER_HYPERPARAMETERS (the reproduction's paper settings use them).
    assert PAPER_HYPERPARAMETERS["RobustRooms-v0"] == dict(
        learning_rate=1e-2, ent_coef=0.05, batch_size=100, learning_starts=10_000, net_arch=[64, 64]
    )
    # Given values win; the averaged actor's options are defaulted together or not at all.
    mine = ROSAC(
        "MultiTaskPolicy",
        "RobustRooms-v0",
        batch_size=100,
        learning_rate=3e-3,
        subtask_timeouts="bootstrap",
        policy_kwargs={"acting_actor_tau": 0.001, "target_actor": True},
    )
    assert (mine.batch_size, mine.lr_schedule(0.0), mine.subtask_timeouts) == (100, 3e-3, "bootstrap")
    assert mine.policy.acting_actor_tau == 0.001 and not mine.policy.deterministic_target_actor
    assert mine.policy.critic_layer_norm  # not one of the averaged actor's: still defaulted
    # F1/10th keeps its defaults until the study has been run there.
    f110 = ROSAC("MultiTaskPolicy", "RobustF110-v0")
    assert (f110.batch_size, f110.subtask_timeouts, f110.lr_schedule(0.0)) == (128, "bootstrap", 1e-3)
    assert not f110.policy.critic_layer_norm and not f110.policy.target_actor


def test_the_defaults_are_the_study_s_pla_b256_lrdecay_configuration_draw_for_draw():
    """The Rooms sweep of the new defaults ran as the study's method pla_b256_lrdecay (its values
    written out); a model built with the defaults trains to the same parameters."""
    import tomllib

    spec = Path(__file__).resolve().parents[1] / "benchmarks/results/reproduce/rooms-stability/spec.toml"
    explicit = tomllib.loads(spec.read_text())["methods"]["pla_b256_lrdecay"]["hyperparameters"]
    explicit = {**explicit, "learning_rate": schedule_from_data(explicit["learning_rate"])}
    small = dict(learning_starts=200, seed=3)
    trained = []
    for given in ({}, explicit):  # each built and trained before the next: SB3 seeds globally
        model = ROSAC("MultiTaskPolicy", "RobustRooms-v0", **small, **given)
        trained.append(model.learn(600).policy.state_dict())
    first, second = trained
    assert first.keys() == second.keys() and all(th.equal(first[k], second[k]) for k in first)


def test_short_learn_logs_per_subtask_keys():
    model = small_rosac()
    model.learn(400)
    values = model.logger.name_to_value
    for name in ("left", "right", "up"):
        for key in ("critic_loss", "actor_loss", "ent_coef"):
            assert f"train/{key}/{name}" in values
        assert f"rollout/completions/{name}" in values and f"rollout/adversary_choices/{name}" in values


def test_save_load_round_trip_gives_identical_predictions(tmp_path):
    model = small_rosac(ent_coef="auto")
    model.learn(300)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = ROSAC.load(tmp_path / "model")
    obs = {
        "observation": np.random.default_rng(0).uniform(-0.6, 0.6, (7, 2)).astype(np.float32),
        "subtask": np.array([0, 1, 2, 0, 1, 2, 0]),
    }
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    th.testing.assert_close(loaded.ent_coef_values(), model.ent_coef_values())
    assert loaded.subtask_names == model.subtask_names
    loaded.set_env(gym.make("RobustRooms-v0"))
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded.num_timesteps == 350


def test_same_seed_same_losses_and_weights():
    def run(seed):
        model = small_rosac(seed=seed)
        model.learn(300)
        return dict(model.logger.name_to_value), [p.detach().clone() for p in model.policy.parameters()]

    (log_a, params_a), (log_b, params_b), (log_c, _) = run(4), run(4), run(5)
    assert log_a == log_b
    assert all(th.equal(a, b) for a, b in zip(params_a, params_b))
    assert log_a["train/critic_loss"] != log_c["train/critic_loss"]


def test_vec_envs_of_any_size_and_subprocess_snapshots():
    model = small_rosac(make_vec_env("RobustRooms-v0", n_envs=3, seed=0))
    model.learn(300)
    assert model.num_timesteps == 300 and not model._adversary_is_snapshot
    vec = make_vec_env(
        "RobustRooms-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork")
    )
    try:
        model = small_rosac(vec, adversary_sync_freq=50)
        model.learn(300)
        assert model._adversary_is_snapshot and model._last_adversary_sync >= 250
        assert isinstance(vec.get_attr("adversary")[0], EpsilonGreedyAdversary)
    finally:
        vec.close()


@pytest.mark.parametrize("epsilon", [-0.1, 1.5, "half", True])
def test_bad_epsilon_raises(epsilon):
    with pytest.raises(ValueError, match="adversary_epsilon"):
        small_rosac(adversary_epsilon=epsilon)


def test_non_multitask_env_raises():
    with pytest.raises(ValueError, match="multi-task env"):
        ROSAC("MultiTaskPolicy", "Pendulum-v1")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"relabel": "sometimes"}, "relabel"),
        ({"ent_coef": [0.1, 0.2]}, "ent_coef"),
        ({"ent_coef": "magic"}, "ent_coef"),
        ({"batch_size": 0}, "batch_size"),
        ({"use_sde": True}, "gSDE"),
        ({"n_steps": 3}, "n_steps"),
        ({"adversary_sync_freq": 0}, "adversary_sync_freq"),
    ],
)
def test_bad_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        small_rosac(**kwargs)


def test_per_subtask_entropy_coefficients():
    model = small_rosac(ent_coef=[0.01, 0.02, 0.03])
    th.testing.assert_close(model.ent_coef_values(), th.tensor([0.01, 0.02, 0.03]))


def test_policy_routes_each_row_to_its_subtask_network():
    policy = small_rosac().policy
    obs = th.randn(6, 2)
    subtask = th.tensor([0, 1, 2, 2, 1, 0])
    routed = policy._predict({"observation": obs, "subtask": subtask}, deterministic=True)
    for i in range(6):
        single = policy.actor(obs[i].view(1, 1, 2).expand(K, 1, 2), deterministic=True)[subtask[i], 0]
        th.testing.assert_close(routed[i], single)
    with pytest.raises(ValueError, match=r"observation\['subtask'\]"):
        policy._predict({"observation": obs[:1], "subtask": th.tensor([3])})


def test_policy_rejects_plain_spaces():
    with pytest.raises(ValueError, match="multi-task env"):
        MultiTaskPolicy(gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (2,)), lambda _: 1e-3)


# ----------------------------------------------------------------------------- the game feeds it too
class NearExitRooms(RoomsEnv):
    """Rooms starting one step from the exit, so that random actions complete subtasks often."""

    def _sample_initial_state(self, subtask):
        return np.array([[-4.6, 0.5], [4.6, -0.5], [0.5, 4.6]][subtask]) + self.np_random.uniform(-0.2, 0.2, 2)


def test_training_on_the_stagewise_game_equals_training_on_the_env():
    from robust_options.envs.game import StagewiseGame
    from robust_options.envs.game import env as game_env

    def run(env):
        model = small_rosac(env, learning_starts=100, adversary_epsilon=0.5, seed=3)
        model.learn(700)
        return model

    on_env = run(NearExitRooms(max_episode_steps=6))
    on_game = run(StagewiseGame(NearExitRooms(max_episode_steps=6)))
    wrapped = run(game_env(NearExitRooms(max_episode_steps=6)))  # under PettingZoo's wrappers
    assert on_env._choice_counts.sum() > 30  # the adversary's turns were exercised
    for other in (on_game, wrapped):
        np.testing.assert_array_equal(other._choice_counts, on_env._choice_counts)
        assert dict(other.logger.name_to_value) == dict(on_env.logger.name_to_value)
        assert all(th.equal(a, b) for a, b in zip(other.policy.parameters(), on_env.policy.parameters()))
        for field in ("observations", "next_observations", "rewards", "terminals", "completed"):
            np.testing.assert_array_equal(getattr(other.replay_buffer, field), getattr(on_env.replay_buffer, field))
    assert isinstance(on_game.get_env().get_attr("adversary")[0], EpsilonGreedyAdversary)


def test_short_learn_on_f110_end_to_end():
    from robust_options.eval import evaluate

    model = small_rosac("RobustF110-v0", learning_starts=100, batch_size=8)
    assert not model.replay_buffer.relabel  # the walls differ per segment: no relabelling functions
    assert model.policy.actor.latent.net[0].weight.shape == (5, 1081, 16)
    model.learn(300)
    assert model.num_timesteps == 300
    result = evaluate(model, "RobustF110-v0", "random", length=2, n_episodes=4, seed=0, progress_bar=False)
    assert result.episodes_run == 4 and 0.0 <= result.success_rate <= 1.0


# ---------------------------------------------------------------------------- SB3 conformance (issue 18)


def test_a_reward_wrapper_turns_auto_relabelling_off_and_reaches_the_critics():
    env = gym.wrappers.TransformReward(gym.make("RobustRooms-v0"), lambda r: 100.0 * r)
    model = small_rosac(env, learning_starts=20)
    with pytest.warns(UserWarning, match="relabelling is turned off"):
        model.learn(60)
    assert model.subtask_functions is None and model.replay_buffer.subtask_functions is None
    batch = model.replay_buffer.sample_subtasks(8)
    stored = model.replay_buffer.rewards[: model.replay_buffer.size()]
    # The training batch holds the wrapped rewards, not ones recomputed from the env's functions.
    assert set(np.round(batch.rewards.numpy().ravel(), 3)) <= set(np.round(stored, 3))
    assert stored.min() < -100


def test_a_reward_wrapper_with_forced_relabelling_is_refused():
    env = gym.wrappers.TransformReward(gym.make("RobustRooms-v0"), lambda r: 100.0 * r)
    model = small_rosac(env, relabel=True, learning_starts=20)
    with pytest.raises(ValueError, match=r"relabel.*reward wrapper"):
        model.learn(5)


def test_unwrapped_rooms_keeps_relabelling_through_completions_and_crashes():
    model = small_rosac(learning_starts=10**6)
    model.learn(400)
    assert model.subtask_functions is not None


def test_rosac_is_an_off_policy_algorithm_with_sac_s_save_layout():
    from stable_baselines3 import SAC
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    model = small_rosac(ent_coef="auto")
    assert isinstance(model, OffPolicyAlgorithm) and not isinstance(model, SAC)
    assert model.actor is model.policy.actor and model.critic_target is model.policy.critic_target
    assert model._get_torch_save_params() == (
        ["ROSAC_file__load_it_with_ROSAC_load", "policy", "actor.optimizer", "critic.optimizer", "ent_coef_optimizer"],
        ["log_ent_coef"],
    )
    assert not hasattr(model, "batch_norm_stats")


def test_critic_target_stays_in_evaluation_mode():
    model = small_rosac(learning_starts=5)
    model.policy.set_training_mode(True)
    assert model.policy.actor.training and model.policy.critic.training
    assert not model.policy.critic_target.training
    model.learn(20)
    assert not model.policy.critic_target.training


def test_noise_is_drawn_on_the_generator_s_device_whatever_the_tensor_s():
    """CPU-only check that a CPU generator never meets a tensor of another device in ``th.randn``."""
    from robust_options.algos.common.networks import standard_normal

    generator = th.Generator().manual_seed(0)
    before = generator.get_state()
    noise = standard_normal((4, 3), th.empty(1, device="meta"), generator)
    assert noise.device.type == "meta" and noise.shape == (4, 3)
    assert not th.equal(generator.get_state(), before)  # the numbers came from the CPU generator
    expected = th.randn((4, 3), generator=th.Generator().manual_seed(0))
    assert th.equal(standard_normal((4, 3), th.empty(1), th.Generator().manual_seed(0)), expected)


def test_the_actor_is_an_sb3_policy_that_predicts_like_the_model(tmp_path):
    from stable_baselines3.common.policies import BasePolicy

    from robust_options.algos.rosac.policies import MultiTaskActor

    model = small_rosac()
    obs = {"observation": np.random.default_rng(0).uniform(-0.5, 0.5, (6, 2)).astype(np.float32)}
    obs["subtask"] = np.array([0, 1, 2, 2, 1, 0])
    assert isinstance(model.actor, BasePolicy)
    expected = model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(model.actor.predict(obs, deterministic=True)[0], expected)
    model.actor.save(tmp_path / "actor.pkl")
    loaded = MultiTaskActor.load(tmp_path / "actor.pkl")
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], expected)


@pytest.mark.parametrize(("net_arch", "expected"), [(None, [256, 256]), ([8], [8]), ({"pi": [8], "qf": [4]}, None)])
def test_policy_net_arch_says_what_was_built(net_arch, expected):
    model = ROSAC("MultiTaskPolicy", "RobustRooms-v0", policy_kwargs=dict(net_arch=net_arch))
    assert model.policy.net_arch == (expected if expected is not None else {"pi": [8], "qf": [4]})
    widths = [layer.out_features for layer in model.policy.actor.latent.net if hasattr(layer, "out_features")]
    assert widths == (expected or [8])


def test_a_log_std_floor_bounds_every_actor_s_noise_and_survives_save_load(tmp_path):
    model = small_rosac(policy_kwargs=dict(net_arch=[16, 16], log_std_min=-2.0, target_actor=True))
    plain = small_rosac()
    features = model.policy.features(th.zeros(3, 4, 2))
    for policy in (model.policy, plain.policy):
        with th.no_grad():
            policy.actor.log_std.bias.fill_(-10.0)  # a collapsed noise: every pre-squash log std at -10
            policy.actor.log_std.weight.zero_()
    assert th.all(model.policy.actor.distribution(features)[1] == -2.0)
    assert th.all(plain.policy.actor.distribution(features)[1] == -10.0)  # SB3's floor, -20, does not bind
    model.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip")
    assert loaded.policy.actor.log_std_min == loaded.policy.actor_target.log_std_min == -2.0
    for bad in (3.0, -25.0, float("nan")):
        with pytest.raises(ValueError, match="log_std_min must"):
            small_rosac(policy_kwargs=dict(net_arch=[16, 16], log_std_min=bad))

"""AROSAC, DAGGER and NAIVE: the per-subtask trainer, D, determinism across backends, save/load, evaluation."""

from __future__ import annotations

import dataclasses
import json
import pickle
import tempfile
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch.nn import functional as F

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos import AROSAC, DAGGER, NAIVE, MultiTaskPolicy
from robust_options.algos.arosac import arosac as arosac_module
from robust_options.algos.arosac.parallel import SequentialBackend, assign_subtasks
from robust_options.algos.arosac.subtask_training import (
    FrozenValue,
    PolicySpec,
    SubtaskReplayBuffer,
    SubtaskSAC,
    SubtaskTrainer,
    TrainerConfig,
    load_multitask_weights,
    load_sac_weights,
    multitask_weights,
    sac_weights,
    value_payload,
)
from robust_options.algos.registry import get_algorithm
from robust_options.envs.core import get_multitask_env
from robust_options.envs.rooms import RoomsEnv
from robust_options.envs.wrappers import SubtaskMDP
from robust_options.eval import RobustEvalCallback, evaluate

K = 3
RIGHT = 1
STEPS = 200  # SAC steps per subtask per iteration
TINY = dict(
    steps_per_iteration=STEPS,
    n_rollouts=5,
    learning_starts=100,
    batch_size=32,
    policy_kwargs=dict(net_arch=[16, 16]),
    seed=0,
)


def tiny(cls=AROSAC, env="RobustRooms-v0", **kwargs):
    options = {**TINY, "backend": "sequential"}
    if cls is NAIVE:
        del options["n_rollouts"]  # NAIVE takes none
    options.update(kwargs)
    return cls("MultiTaskPolicy", gym.make(env) if isinstance(env, str) else env, **options)


def state_of(model) -> dict[str, th.Tensor]:
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def assert_same_state(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert th.equal(a[key], b[key]), key


def same_initial_states(a, b) -> bool:
    return len(a) == len(b) and all(
        len(x) == len(y) and all(np.array_equal(u, v) for u, v in zip(x, y)) for x, y in zip(a, b)
    )


def rooms_observations(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "observation": rng.uniform(-0.6, 0.6, (n, 2)).astype(np.float32),
        "subtask": rng.integers(K, size=n),
    }


# ----------------------------------------------------------------------------- weights between SB3 and the stack
class LinearExtractor(BaseFeaturesExtractor):
    """A features extractor with weights (SB3's MlpPolicy has none: a Flatten)."""

    def __init__(self, observation_space: spaces.Box) -> None:
        super().__init__(observation_space, features_dim=8)
        self.linear = th.nn.Linear(int(np.prod(observation_space.shape)), 8)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.tanh(self.linear(observations))


@pytest.mark.parametrize(
    "options, shared_extractor",
    [
        (dict(ent_coef=0.05), False),
        (dict(ent_coef="auto", target_update_interval=2, gradient_steps=2), False),
        (dict(ent_coef="auto_0.3", use_sde=True), False),
        (dict(ent_coef=0.05), True),
    ],
    ids=["fixed", "auto", "sde", "shared-extractor"],
)
def test_the_subtask_sac_trains_bit_for_bit_as_sb3_sac(options, shared_extractor):
    """SubtaskSAC's cheaper update (frozen critics in the actor's loss, ...) changes no number."""
    policy_kwargs: dict = dict(net_arch=[16, 16])
    if shared_extractor:  # an extractor with weights, shared by actor and critics
        policy_kwargs.update(share_features_extractor=True, features_extractor_class=LinearExtractor)
    models = []
    for cls in (SAC, SubtaskSAC):
        model = cls(
            "MlpPolicy",
            gym.make("Pendulum-v1"),
            learning_starts=64,
            batch_size=32,
            policy_kwargs=policy_kwargs,
            seed=3,
            device="cpu",
            **options,
        )
        model.learn(300)
        models.append(model)
    sb3, ours = models
    assert ours._n_updates == sb3._n_updates > 200
    for key, value in sb3.policy.state_dict().items():
        assert th.equal(ours.policy.state_dict()[key], value), key
    for name in ("actor", "critic"):
        assert (
            getattr(ours, name).optimizer.state_dict()["state"].keys()
            == getattr(sb3, name).optimizer.state_dict()["state"].keys()
        )
    if sb3.log_ent_coef is not None:
        assert th.equal(ours.log_ent_coef, sb3.log_ent_coef)
    train_logs = {k: v for k, v in sb3.logger.name_to_value.items() if k.startswith("train/")}
    assert train_logs and {k: ours.logger.name_to_value[k] for k in train_logs} == train_logs
    assert all(param.requires_grad for param in ours.critic.parameters())


def wide_subtask_sac(**kwargs) -> SubtaskSAC:
    """A SubtaskSAC on F1/10th's first segment (1,081 LiDAR ranges: the wide first layers)."""
    mdp = SubtaskMDP(gym.make("RobustF110-v0"), 0, bonus="plain", start="naive")
    options = dict(learning_starts=100, batch_size=64, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    return SubtaskSAC("MlpPolicy", mdp, **{**options, **kwargs})


def set_first_layer_dtype(model: SubtaskSAC, dtype: th.dtype | None) -> None:
    for layer in model.first_layers:
        layer.compute_dtype = dtype


def test_bf16_subtask_sac_multiplies_its_first_layers_in_bfloat16_only_while_training():
    model = wide_subtask_sac(precision="bf16")
    policy = model.policy
    # The actor's first layer, each critic's and each target critic's, in place, same parameters.
    assert len(model.first_layers) == 5
    assert model.first_layers[0] is policy.actor.latent_pi[0]
    # The actor reads the 1,081 ranges; the critics the ranges and the steering.
    assert [layer.in_features for layer in model.first_layers] == [1081] + [1082] * 4
    assert model.first_layers[0].weight is next(iter(model.actor.optimizer.param_groups[0]["params"]))
    seen: list[tuple[bool, th.dtype | None]] = []
    for layer in model.first_layers:
        layer.register_forward_hook(lambda module, args, out: seen.append((module.training, module.compute_dtype)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no fast bf16 on this CPU: emulated
        model.learn(150)
    assert {dtype for _, dtype in seen} == {None, th.bfloat16}  # acting in float32, updates in bfloat16
    assert all(layer.compute_dtype is None for layer in model.first_layers)  # float32 again after train()
    for param in policy.parameters():
        assert param.dtype == th.float32 and (param.grad is None or param.grad.dtype == th.float32)
    state = model.critic.optimizer.state_dict()["state"]
    assert state and all(s["exp_avg"].dtype == th.float32 for s in state.values())


def test_bf16_subtask_sac_stays_close_to_float32_on_a_fixed_batch():
    model = wide_subtask_sac()
    model.learn(300)
    th.manual_seed(0)
    batch = model.replay_buffer.sample(128)

    def outputs(dtype: th.dtype | None) -> tuple[th.Tensor, th.Tensor]:
        set_first_layer_dtype(model, dtype)
        try:
            with th.no_grad():
                q_values = th.cat(model.critic(batch.observations, batch.actions), dim=1)
                mean = model.actor.get_action_dist_params(batch.observations)[0]
        finally:
            set_first_layer_dtype(model, None)
        return q_values, mean

    (q32, mean32), (q16, mean16) = outputs(None), outputs(th.bfloat16)
    assert not th.equal(q16, q32)  # the products did run in bfloat16
    assert (q16 - q32).abs().max() <= 0.02 * q32.abs().max()
    assert (mean16 - mean32).abs().max() <= 0.02 * mean32.abs().max()

    # One update from the same state and the same batch moves the parameters the same way (Adam
    # divides by the gradients' running scale, so the tiniest coordinates differ most: 0.989 here).
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    optimizers = [model.actor.optimizer, model.critic.optimizer]
    saved = [opt.state_dict() for opt in optimizers]
    steps = {}
    for precision in ("fp32", "bf16"):
        model.policy.load_state_dict(start)
        for opt, state in zip(optimizers, saved):
            opt.load_state_dict(state)
        model.set_precision(precision)
        model.set_random_seed(1)  # the same batch and the same action noise
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.train(1, batch_size=64)
        steps[precision] = th.cat([(v - start[k]).flatten() for k, v in model.policy.state_dict().items()])
    assert steps["fp32"].abs().sum() > 0
    assert F.cosine_similarity(steps["fp32"], steps["bf16"], dim=0) > 0.98


def test_random_steps_act_at_random_while_training_from_learning_starts():
    def run(learning_starts, **kwargs):
        mdp = SubtaskMDP(gym.make("RobustRooms-v0"), RIGHT, bonus="plain", start="naive")
        options = dict(batch_size=16, policy_kwargs=dict(net_arch=[8, 8]), seed=0, device="cpu")
        model = SubtaskSAC("MlpPolicy", mdp, learning_starts=learning_starts, **options, **kwargs)
        model.learn(300)
        return model.replay_buffer.actions[:300, 0], model.policy.state_dict()

    # The authors' warm-up: random actions for 200 steps, updates from 50.
    early_updates, early_weights = run(50, random_steps=200)
    sb3_late, late_weights = run(200)  # SB3's rule: random and untrained until 200
    sb3_early, _ = run(50)
    # The first 200 actions are the same uniform draws as SB3's with learning_starts=200 ...
    np.testing.assert_array_equal(early_updates[:200], sb3_late[:200])
    # ... where SB3's with learning_starts=50 acts with its policy from step 50 on,
    assert not np.array_equal(early_updates[50:200], sb3_early[50:200])
    # and the networks trained from step 50, not 200.
    assert not all(th.equal(early_weights[k], late_weights[k]) for k in early_weights)
    model = tiny(random_steps=250)
    assert model.config.random_steps == 250 and model.trainer_config().random_steps == 250
    assert tiny().config.random_steps is None
    with pytest.raises(ValueError, match="random_steps must be a non-negative integer or None"):
        tiny(random_steps=-1)


def test_subtask_sac_precision_is_fp32_or_bf16():
    with pytest.raises(ValueError, match="precision"):
        wide_subtask_sac(precision="auto")  # resolved by the trainer, never passed on as is
    with pytest.raises(ValueError, match="precision"):
        tiny(AROSAC, precision="half")


def test_the_trainer_resolves_auto_precision_on_its_cpu():
    env = NearExitRooms()
    spec = PolicySpec(env.observation_space, env.action_space, net_arch=[8, 8])
    policy = spec.build()
    value = FrozenValue(spec, value_payload(policy, [0.0] * K))
    for asked, expected in (("auto", "fp32"), ("fp32", "fp32"), ("bf16", "bf16")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            config = trainer_config(precision=asked)
            trainer = SubtaskTrainer(NearExitRooms, RIGHT, config, multitask_weights(policy, RIGHT), value, seed=1)
        assert trainer.model.precision == expected  # Rooms' 2 features: "auto" is float32 on any CPU
        trainer.close()


def test_a_model_trained_in_bf16_saves_and_loads_with_identical_predictions(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = {precision: tiny(AROSAC, seed=0, precision=precision) for precision in ("fp32", "bf16")}
        for model in models.values():
            model.learn(10**6, max_iterations=1)
    bf16 = models["bf16"]
    assert bf16.config.precision == "bf16" and bf16.trainer_config().precision == "bf16"
    # The subtask SACs multiplied in bfloat16: the same seed gives other networks than float32.
    assert any(not th.equal(a, b) for a, b in zip(state_of(bf16).values(), state_of(models["fp32"]).values()))
    bf16.save(tmp_path / "model.zip")
    loaded = AROSAC.load(tmp_path / "model.zip", device="cpu")
    assert loaded.config.precision == "bf16"
    assert AROSAC.load(tmp_path / "model.zip", device="cpu", precision="fp32").trainer_config().precision == "fp32"
    with pytest.raises(ValueError, match="precision"):
        AROSAC.load(tmp_path / "model.zip", device="cpu", precision="half")
    assert_same_state(state_of(bf16), state_of(loaded))
    observations = rooms_observations(32)
    for deterministic in (True, False):
        th.manual_seed(5)
        ours = bf16.predict(observations, deterministic=deterministic)[0]
        th.manual_seed(5)
        np.testing.assert_array_equal(ours, loaded.predict(observations, deterministic=deterministic)[0])
    for model in models.values():
        model.close()


def test_sb3_weights_fill_one_slice_of_the_multitask_policy():
    env = gym.make("RobustRooms-v0")
    spec = PolicySpec(env.observation_space, env.action_space, net_arch=[16, 16])
    policy = spec.build()
    untouched = multitask_weights(policy, 0)
    sac = SAC("MlpPolicy", RoomsSubtaskBox(), policy_kwargs=dict(net_arch=[16, 16]), seed=3)
    load_multitask_weights(policy, 2, sac_weights(sac.policy))

    observations = th.as_tensor(np.random.default_rng(0).uniform(-0.6, 0.6, (8, 2)), dtype=th.float32)
    with th.no_grad():
        mine = policy.actor(policy.features(observations).expand(K, 8, 2), deterministic=True)[2]
        theirs = sac.policy.actor(observations, deterministic=True)
        actions = th.as_tensor(np.random.default_rng(1).uniform(-1, 1, (8, 2)), dtype=th.float32)
        q_mine = policy.critic(observations.expand(K, 8, 2), actions.expand(K, 8, 2))[:, 2]
        q_theirs = th.stack([q(th.cat([observations, actions], 1))[:, 0] for q in sac.policy.critic.q_networks])
    th.testing.assert_close(mine, theirs)
    th.testing.assert_close(q_mine, q_theirs)
    assert multitask_weights(policy, 0).allclose(untouched)  # other subtasks keep theirs
    assert multitask_weights(policy, 2).allclose(sac_weights(sac.policy))

    # And back: slice 1 into a fresh SAC.
    other = SAC("MlpPolicy", RoomsSubtaskBox(), policy_kwargs=dict(net_arch=[16, 16]), seed=4)
    load_sac_weights(other.policy, multitask_weights(policy, 1))
    assert sac_weights(other.policy).allclose(multitask_weights(policy, 1))


def test_weights_of_another_shape_are_refused():
    env = gym.make("RobustRooms-v0")
    policy = PolicySpec(env.observation_space, env.action_space, net_arch=[16, 16]).build()
    sac = SAC("MlpPolicy", RoomsSubtaskBox(), policy_kwargs=dict(net_arch=[8, 8]))
    with pytest.raises(ValueError, match="net_arch"):
        load_multitask_weights(policy, 0, sac_weights(sac.policy))
    with pytest.raises(ValueError, match="out of range"):
        multitask_weights(policy, K)


class RoomsSubtaskBox(gym.Env):
    """The spaces of a Rooms subtask MDP, for building SB3 SACs without an env."""

    observation_space = spaces.Box(-7 / 6, 7 / 6, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, True, False, {}


# ----------------------------------------------------------------------------- the frozen value and relabelling
def test_frozen_value_is_the_policy_soft_value():
    env = gym.make("RobustRooms-v0")
    spec = PolicySpec(env.observation_space, env.action_space, net_arch=[16, 16])
    th.manual_seed(0)
    policy = spec.build()
    ent = np.array([0.1, 0.2, 0.3], dtype=np.float32)
    value = FrozenValue(spec, value_payload(policy, ent))
    candidates = np.random.default_rng(0).uniform(-0.6, 0.6, (5, K, 2)).astype(np.float32)
    batch = value.batch_candidate_values(candidates, th.Generator().manual_seed(1))
    with th.no_grad():
        features = policy.features(th.as_tensor(candidates)).transpose(0, 1)
        expected = policy.soft_value(features, th.as_tensor(ent), generator=th.Generator().manual_seed(1)).T
    np.testing.assert_allclose(batch, expected.numpy(), rtol=1e-6)
    single = value.candidate_values(candidates[0], th.Generator().manual_seed(2))
    assert single.shape == (K,)


class KnownValue:
    """V(candidates) = row index of the candidate's subtask + its first coordinate (no sampling)."""

    def batch_candidate_values(self, candidates, generator):
        return np.arange(K)[None, :] + np.asarray(candidates)[..., 0]


def completion_info(plain, candidates, allowed):
    return [
        {
            "subtask_completed": True,
            "plain_reward": plain,
            "candidate_observations": np.asarray(candidates, np.float32),
            "allowed_next_subtasks": np.asarray(allowed),
        }
    ]


def test_relabelling_recomputes_completion_rewards_and_forgets_overwritten_steps():
    buffer = SubtaskReplayBuffer(
        4, RoomsSubtaskBox.observation_space, RoomsSubtaskBox.action_space, device="cpu", store_completions=True
    )
    zero = np.zeros((1, 2), np.float32)
    add = lambda reward, infos: buffer.add(zero, zero, zero, np.array([reward]), np.array([True]), infos)  # noqa: E731
    add(-1.0, [{}])
    add(30.0, completion_info(25.0, [[0.5, 0.0], [0.1, 0.0], [0.3, 0.0]], [True, True, False]))
    add(-2.0, [{"subtask_completed": False}])
    add(20.0, completion_info(24.0, [[-1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]], [False, True, True]))
    assert buffer.relabel_completions(KnownValue(), 0.9, th.Generator()) == 2
    # Row 1: min(0 + 0.5, 1 + 0.1) = 0.5 (candidate 2 not allowed); row 3: min(1 - 1, 2 - 1) = 0.
    np.testing.assert_allclose(buffer.rewards[:, 0], [-1.0, 25.0 + 0.9 * 0.5, -2.0, 24.0 + 0.9 * 0.0], rtol=1e-6)
    add(-3.0, [{}])  # overwrites position 0 (not a completion)
    add(-4.0, [{}])  # overwrites the completion at position 1
    assert sorted(buffer.completions) == [3]
    assert buffer.relabel_completions(KnownValue(), 0.5, th.Generator()) == 1
    np.testing.assert_allclose(buffer.rewards[:, 0], [-3.0, -4.0, -2.0, 24.0], rtol=1e-6)


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_a_pickled_subtask_buffer_holds_only_its_written_rows_and_comes_back_whole(optimize_memory_usage):
    space = spaces.Box(-1.0, 1.0, (1081,), np.float32)  # F1/10th's LiDAR width
    buffer = SubtaskReplayBuffer(
        20_000, space, spaces.Box(-1.0, 1.0, (2,), np.float32), device="cpu",
        optimize_memory_usage=optimize_memory_usage, handle_timeout_termination=not optimize_memory_usage,
        store_completions=True,
    )  # fmt: skip
    rng = np.random.default_rng(0)
    for t in range(30):
        obs, next_obs = rng.random((2, 1, 1081), dtype=np.float32)
        info = completion_info(1.0, [[0.1, 0.2]], [True]) if t == 7 else [{"TimeLimit.truncated": t == 9}]
        buffer.add(obs, next_obs, rng.random((1, 2)), np.array([float(t)]), np.array([t % 10 == 9]), info)
    data = pickle.dumps(buffer)
    allocated = buffer.observations.nbytes * (1 if optimize_memory_usage else 2)
    assert len(data) < 40 * 1081 * 4 * 2 < allocated / 100  # about 30 rows, not 20,000
    restored = pickle.loads(data)
    assert (restored.pos, restored.full, restored.buffer_size) == (30, False, 20_000)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        old, new = getattr(buffer, name, None), getattr(restored, name, None)
        if old is None:
            assert new is None
            continue
        assert new.shape == old.shape and new.dtype == old.dtype
        np.testing.assert_array_equal(new, old)  # the rows past pos are zeros on both sides
    assert sorted(restored.completions) == [7]
    np.random.seed(3)  # noqa: NPY002 - SB3's buffers sample from the global generator
    before = buffer.sample(8)
    np.random.seed(3)  # noqa: NPY002
    after = restored.sample(8)
    for x, y in zip(before, after):
        th.testing.assert_close(x, y, rtol=0, atol=0)
    # A full (wrapped) buffer pickles every row.
    small = SubtaskReplayBuffer(4, space, spaces.Box(-1.0, 1.0, (2,), np.float32), device="cpu")
    for t in range(6):
        obs, next_obs = rng.random((2, 1, 1081), dtype=np.float32)
        small.add(obs, next_obs, rng.random((1, 2)), np.array([t]), np.array([False]), [{}])
    again = pickle.loads(pickle.dumps(small))
    assert again.full and again.pos == small.pos
    np.testing.assert_array_equal(again.observations, small.observations)


class NearExitRooms(RoomsEnv):
    """Rooms whose episodes start one step from the subtask's exit, so random actions complete often."""

    def _sample_initial_state(self, subtask):
        return np.array([(-4.6, 0.0), (4.6, 0.0), (0.0, 4.6)][subtask])


def trainer_config(**overrides) -> TrainerConfig:
    options = dict(
        bonus="robust", start="env", mix=0.75, learning_rate=1e-3, batch_size=16, ent_coef=0.05,
        buffer_size=10_000, learning_starts=50, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1,
        target_entropy="auto", net_arch=[8, 8],
    )  # fmt: skip
    options.update(overrides)
    return TrainerConfig(**options)


def test_trainer_keeps_its_buffer_and_relabels_old_completions_with_the_new_value(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where SB3's default logger makes folders
    env = NearExitRooms()
    spec = PolicySpec(env.observation_space, env.action_space, net_arch=[8, 8])
    th.manual_seed(0)
    policy = spec.build()
    # No entropy term in V~, so a resampled action moves V~ only a little (random critics are flat).
    value = FrozenValue(spec, value_payload(policy, [0.0] * K))
    trainer = SubtaskTrainer(NearExitRooms, RIGHT, trainer_config(), multitask_weights(policy, RIGHT), value, seed=1)
    first = trainer.train_iteration(100, seed=11)
    buffer = trainer.model.replay_buffer
    assert first.steps == 100 and buffer.size() == 100
    assert first.statistics["completions"] > 0 and first.relabelled == 0
    completions = sorted(buffer.completions)
    assert len(completions) == first.statistics["completions"]
    before = buffer.rewards[:, 0].copy()
    # A new frozen value: the critics' output layers shifted by +10, so every V~ rises by 10.
    with th.no_grad():
        for q in policy.critic_target.q_networks.net[-1:]:
            q.bias += 10.0
    value.load(value_payload(policy, [0.0] * K))
    second = trainer.train_iteration(100, seed=12)
    assert second.relabelled == len(completions)
    assert buffer.size() == 200  # the same buffer, carried over
    plain = np.array([buffer.completions[p][0] for p in completions])
    raised = (buffer.rewards[completions, 0] - plain) / 0.99
    old = (before[completions] - plain) / 0.99
    np.testing.assert_allclose(raised - old, 10.0, atol=0.3)  # V~ resampled, but shifted by 10
    others = np.setdiff1d(np.arange(100), completions)
    np.testing.assert_array_equal(buffer.rewards[others, 0], before[others])
    assert list(tmp_path.glob("SB3-*")) == []  # no SB3 log folder per learn() call
    trainer.close()


# ----------------------------------------------------------------------------- the algorithms
def test_initial_state_set_grows_from_rollouts_and_counts_their_steps():
    model = tiny()
    model.learn(10**6, max_iterations=1)
    first = [len(states) for states in model.initial_states]
    log = model.iteration_log[0]
    # Every rollout starts one subtask, plus one per jump: at least n_rollouts start states.
    assert sum(first) >= TINY["n_rollouts"]
    assert log["train_steps"] == K * STEPS
    assert log["rollout_steps"] > 0
    assert model.num_timesteps == log["train_steps"] + log["rollout_steps"]
    model.learn(10**6, max_iterations=1, reset_num_timesteps=False)
    second = [len(states) for states in model.initial_states]
    assert sum(second) >= sum(first) + TINY["n_rollouts"]
    assert all(b >= a for a, b in zip(first, second))
    # The workers got D: each subtask MDP holds the states of the iterations before its training.
    for worker in model._backend.workers:
        for k, trainer in worker.trainers.items():
            assert len(trainer.mdp.initial_states) == first[k]
            for state in trainer.mdp.initial_states:
                RoomsEnv()._check_initial_state(state, k)  # valid start states of that subtask
    model.close()


def test_naive_never_uses_an_initial_state_set():
    model = tiny(NAIVE)
    model.learn(10**6, max_iterations=2)
    assert model.initial_states == [[], [], []]
    assert all(log["rollout_steps"] == 0 for log in model.iteration_log)
    assert model.num_timesteps == 2 * K * STEPS
    for worker in model._backend.workers:
        for trainer in worker.trainers.values():
            assert trainer.mdp.start == "naive" and trainer.mdp.initial_states == []
            assert trainer.mdp.bonus == "plain"
    with pytest.raises(ValueError, match="no initial-state set"):
        tiny(NAIVE, n_rollouts=10)
    model.close()


def test_dagger_never_uses_the_robust_bonus(monkeypatch):
    sent: dict[str, list] = {"DAGGER": [], "AROSAC": []}
    original = SequentialBackend.train_iteration
    for cls in (DAGGER, AROSAC):

        def spy(self, steps, seeds, value, initial_states, *args, name=cls.__name__, **kwargs):
            sent[name].append(value)
            return original(self, steps, seeds, value, initial_states, *args, **kwargs)

        monkeypatch.setattr(SequentialBackend, "train_iteration", spy)
        model = tiny(cls)
        model.learn(10**6, max_iterations=1)
        robust = cls is AROSAC
        for worker in model._backend.workers:
            assert (worker.value is not None) == robust
            for trainer in worker.trainers.values():
                assert trainer.mdp.bonus == ("robust" if robust else "plain")
                assert trainer.model.replay_buffer.store_completions == robust
        assert sum(len(d) for d in model.initial_states) > 0  # DAGGER aggregates D like AROSAC
        model.close()
    assert sent["DAGGER"] == [None]
    assert len(sent["AROSAC"]) == 1
    assert all(set(value) == {"state", "ent_coef"} for value in sent["AROSAC"])


def two_iterations(**options):
    """Train a tiny AROSAC for two iterations; return its weights, step count and |D| per subtask."""
    model = tiny(**options)
    model.learn(10**6, max_iterations=2)
    result = (state_of(model), model.num_timesteps, [len(d) for d in model.initial_states])
    model.close()
    return result


@pytest.fixture(scope="module")
def sequential_run():
    return two_iterations(backend="sequential")


def assert_same_run(a, b) -> None:
    assert_same_state(a[0], b[0])
    assert a[1:] == b[1:]


def test_parallel_and_sequential_runs_give_the_same_weights(sequential_run):
    assert_same_run(two_iterations(backend="process", n_workers=2), sequential_run)
    other = tiny(seed=1)
    other.learn(10**6, max_iterations=1)
    assert not th.equal(state_of(other)["actor.mu.weight"], sequential_run[0]["actor.mu.weight"])  # seeds matter
    other.close()


def test_worker_count_does_not_change_the_result(sequential_run):
    assert_same_run(two_iterations(backend="sequential", n_workers=3), sequential_run)
    assert assign_subtasks(3, 2) == [[0, 2], [1]]
    assert assign_subtasks(3, 5) == [[0], [1], [2]]


def test_two_learn_calls_continue_the_same_sacs(sequential_run):
    model = tiny()
    model.learn(10**6, max_iterations=1)
    model.learn(10**6, max_iterations=1, reset_num_timesteps=False)
    assert_same_run((state_of(model), model.num_timesteps, [len(d) for d in model.initial_states]), sequential_run)
    for worker in model._backend.workers:
        for trainer in worker.trainers.values():
            assert trainer.model.replay_buffer.size() == 2 * STEPS  # one buffer per subtask, kept
    model.close()


def test_ray_backend_runs_a_short_arosac_with_the_same_result(sequential_run):
    ray = pytest.importorskip("ray")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = two_iterations(backend="ray", n_workers=2)
    finally:
        if started:
            ray.shutdown()
    assert_same_run(on_ray, sequential_run)


# ----------------------------------------------------------------------------- SB3 API
@pytest.mark.parametrize("cls", [AROSAC, DAGGER, NAIVE])
def test_save_load_round_trip_and_evaluation(cls, tmp_path):
    model = tiny(cls)
    model.learn(10**6, max_iterations=1)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = cls.load(path)
    assert type(loaded) is cls and loaded.num_timesteps == model.num_timesteps
    assert loaded.iteration == 1 and same_initial_states(loaded.initial_states, model.initial_states)
    np.testing.assert_array_equal(loaded.ent_coef_values, model.ent_coef_values)
    assert_same_state(state_of(model), state_of(loaded))
    observations = rooms_observations(16)
    np.testing.assert_array_equal(
        model.predict(observations, deterministic=True)[0], loaded.predict(observations, deterministic=True)[0]
    )
    # Through robust_options.eval, exactly like ROSAC: same numbers for the model and its copy.
    results = [evaluate(m, "RobustRooms-v0", "exhaustive", length=2, n_episodes=3, seed=0) for m in (model, loaded)]
    assert results[0].to_dict()["task_success_rates"] == results[1].to_dict()["task_success_rates"]
    assert len(results[0].task_success_rates) == K**2
    random = evaluate(loaded, "RobustRooms-v0", "random", length=2, n_episodes=4, seed=0)
    assert random.n_episodes == 4 and 0.0 <= random.success_rate <= 1.0
    model.close()
    # A loaded model trains on (fresh workers from the saved networks).
    resumed = cls.load(path, env=gym.make("RobustRooms-v0"))
    resumed.backend = "sequential"
    resumed.learn(10**6, max_iterations=1, reset_num_timesteps=False)
    assert resumed.iteration == 2 and resumed.num_timesteps > model.num_timesteps
    resumed.close()


class CountSteps(BaseCallback):
    def __init__(self, stop_after: int | None = None) -> None:
        super().__init__()
        self.seen: list[int] = []
        self.stop_after = stop_after

    def _on_step(self) -> bool:
        self.seen.append(self.num_timesteps)
        return self.stop_after is None or self.n_calls < self.stop_after


def test_callbacks_see_every_step_and_can_stop_training(tmp_path):
    counter = CountSteps()
    evaluation = RobustEvalCallback(
        "RobustRooms-v0", eval_freq=500, length=2, adversaries=["random"], n_episodes=4, evaluate_at_end=False
    )
    checkpoints = CheckpointCallback(save_freq=K * STEPS, save_path=str(tmp_path), name_prefix="arosac")
    model = tiny()
    model.learn(2 * K * STEPS, callback=[counter, evaluation, checkpoints], progress_bar=True)
    assert model.iteration == 2 and model.num_timesteps >= 2 * K * STEPS
    # One on_step per env step used, each at its own step count, as SB3's collect_rollouts.
    assert counter.seen == list(range(1, model.num_timesteps + 1))
    # The networks they see were trained on the whole iteration: an evaluation that falls due waits
    # for the iteration's last step and is stamped with it, once per iteration however many fell due.
    ends = [record["num_timesteps"] for record in model.iteration_log]
    assert ends[-1] == model.trained_timesteps == model.num_timesteps
    expected, due = [], 500
    for end in ends:
        if end >= due:
            expected.append(end)
            due = (end // 500 + 1) * 500
    assert len(expected) == 2 and [row["timesteps"] for row in evaluation.rows] == expected
    # SB3's CheckpointCallback counts calls, so its files are named after the steps they fell due at.
    names = sorted(path.name for path in tmp_path.glob("arosac_*_steps.zip"))
    due = range(K * STEPS, model.num_timesteps + 1, K * STEPS)
    assert names == sorted(f"arosac_{n}_steps.zip" for n in due)

    stopper = CountSteps(stop_after=5)
    model.learn(10**6, callback=stopper, reset_num_timesteps=False)
    assert model.iteration == 3  # the iteration in flight finishes, then training stops
    model.close()


def test_registry_and_cli_train_arosac(tmp_path):
    from robust_options.cli import main

    for name, cls in (("arosac", AROSAC), ("dagger", DAGGER), ("naive", NAIVE)):
        spec = get_algorithm(name)
        assert spec.hyperparameters("RobustRooms-v0")["learning_rate"] == 1e-2
        assert isinstance(spec.make(gym.make("RobustRooms-v0"), seed=0, backend="sequential"), cls)
    out = tmp_path / "run"
    code = main(
        [
            "train", "rooms", "--algo", "dagger", "--steps", "500", "--out", str(out), "--no-progress",
            "--eval-freq", "0", "--checkpoint-freq", "0",
            "--set", "steps_per_iteration=100", "--set", "n_rollouts=2", "--set", "learning_starts=50",
            "--set", "backend='sequential'", "--set", "policy_kwargs={'net_arch': [8, 8]}",
        ]
    )  # fmt: skip
    assert code == 0
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "finished" and run["num_timesteps"] >= 500
    loaded = DAGGER.load(out / "model.zip")
    assert loaded.num_timesteps == run["num_timesteps"]
    assert (
        main(["evaluate", str(out), "--adversary", "random", "--length", "2", "--episodes", "3", "--no-progress"]) == 0
    )


def test_defaults_follow_the_paper():
    rooms = AROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"), backend="sequential", seed=0)
    assert (rooms.learning_rate, rooms.config.ent_coef, rooms.config.batch_size) == (1e-2, 0.05, 100)
    assert rooms.policy_kwargs["net_arch"] == [64, 64]
    assert (rooms.steps_per_iteration, rooms.n_rollouts, rooms.config.mix) == (10_000, 100, 0.75)
    assert rooms.config.tau == 0.005 and rooms.config.gamma == 0.99
    assert isinstance(rooms.policy, MultiTaskPolicy)
    naive = NAIVE("MultiTaskPolicy", gym.make("RobustRooms-v0"), backend="sequential", seed=0)
    assert naive.n_rollouts == 0 and naive.start_distribution == "naive"


@pytest.mark.parametrize(("cpus", "expected"), [(1, 1), (2, 3), (16, 3)])
def test_local_processes_default_to_one_per_subtask(monkeypatch, cpus, expected):
    monkeypatch.setattr(arosac_module.os, "sched_getaffinity", lambda pid: set(range(cpus)), raising=False)
    assert arosac_module._default_workers(K) == expected


def test_bad_arguments_are_refused():
    env = gym.make("RobustRooms-v0")
    for kwargs, match in [
        (dict(steps_per_iteration=0), "steps_per_iteration"),
        (dict(n_rollouts=-1), "n_rollouts"),
        (dict(initial_state_mix=1.5), "initial_state_mix"),
        (dict(backend="threads"), "backend"),
        (dict(n_workers=0), "n_workers"),
        (dict(learning_rate=-1e-3), "learning_rate"),
        (dict(train_freq=(1, "close")), "train_freq"),
        (dict(train_freq="4"), "train_freq"),
        (dict(ent_coef="auto", ent_coef_decay=3e-4), "ent_coef_decay"),
        (dict(ent_coef_decay=-1.0), "ent_coef_decay"),
        (dict(rollout_max_subtasks=0), "rollout_max_subtasks"),
        (dict(ent_coef="sometimes"), "ent_coef"),
        (dict(tau=0.0), "tau"),
        (dict(gamma=1.0), "gamma"),
        (dict(policy_kwargs=dict(share_features_extractor=True)), "policy_kwargs"),
        (dict(seed=-1), "seed"),
    ]:
        with pytest.raises(ValueError, match=match):
            AROSAC("MultiTaskPolicy", env, **kwargs)
    with pytest.raises(ValueError, match="multi-task env"):
        AROSAC("MultiTaskPolicy", gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="total_timesteps"):
        tiny().learn(0)


def test_a_loaded_model_without_an_env_cannot_train(tmp_path):
    model = tiny()
    model.save(tmp_path / "untrained.zip")
    loaded = AROSAC.load(tmp_path / "untrained.zip")
    with pytest.raises(ValueError, match="no env"):
        loaded.learn(100)


# ---------------------------------------------------------------------------- SB3 conformance (issue 18)


class Rewards(BaseCallback):
    """Collects ``callback.locals`` as SB3's collect_rollouts gives them."""

    def __init__(self) -> None:
        super().__init__()
        self.rewards: list[float] = []
        self.dones: list[bool] = []

    def _on_step(self) -> bool:
        self.rewards.append(float(self.locals["rewards"][0]))
        self.dones.append(bool(self.locals["dones"][0]))
        assert self.model.observation_space.contains({k: v[0] for k, v in self.locals["new_obs"].items()})
        return True


def test_workers_train_through_the_env_s_wrappers():
    plain, scaled = Rewards(), Rewards()
    tiny(DAGGER, n_rollouts=0).learn(K * STEPS, callback=plain)
    wrapped = gym.wrappers.TransformReward(gym.make("RobustRooms-v0"), lambda r: 100.0 * r)
    tiny(DAGGER, env=wrapped, n_rollouts=0).learn(K * STEPS, callback=scaled)
    # Same seeds, so the same random warm-up steps (learning_starts) of every subtask, rewards x100.
    warm_up = np.arange(K * STEPS) % STEPS < TINY["learning_starts"]
    np.testing.assert_allclose(
        np.asarray(scaled.rewards)[warm_up], 100.0 * np.asarray(plain.rewards)[warm_up], rtol=1e-4
    )


def test_vec_env_wrappers_are_refused():
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    with pytest.raises(ValueError, match="VecNormalize"):
        AROSAC("MultiTaskPolicy", VecNormalize(DummyVecEnv([lambda: gym.make("RobustRooms-v0")])), **TINY)


@pytest.mark.parametrize("cap, expected", [(7, 7), (None, 150), (-1, None)])
def test_env_copies_made_from_a_subprocess_vec_env_keep_its_episode_cap(cap, expected):
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # make(id, max_episode_steps=N) keeps N out of the spec's kwargs, where the copies were made from.
    vec_env = SubprocVecEnv([lambda: gym.make("robust_options:RobustRooms-v0", max_episode_steps=cap)])
    try:
        copy = arosac_module.EnvFactory.from_env(vec_env)()
    finally:
        vec_env.close()
    assert get_multitask_env(copy).max_episode_steps == expected


def resumed_trainers(model):
    return [trainer for worker in model._workers().workers for trainer in worker.trainers.values()]


@pytest.mark.parametrize("how", ["load", "set_env", "close"])
def test_the_tuned_entropy_coefficient_and_optimiser_states_survive(tmp_path, how):
    model = tiny(ent_coef="auto", n_rollouts=0)
    model.learn(2 * K * STEPS)
    saved = model.ent_coef_values.copy()
    assert np.all(saved < 0.999)
    states = [trainer.training_state() for trainer in resumed_trainers(model)]
    if how == "load":
        model.save(tmp_path / "m.zip")
        model.close()
        model = AROSAC.load(tmp_path / "m.zip", env=gym.make("RobustRooms-v0"))
    elif how == "set_env":
        model.set_env(gym.make("RobustRooms-v0"))
    else:
        model.close()
    trainers = resumed_trainers(model)
    for k, trainer in enumerate(trainers):
        assert trainer.ent_coef_value() == pytest.approx(float(saved[k]), rel=1e-6)
        for name in ("actor", "critic", "ent_coef"):
            old, new = states[k][name]["state"], trainer.training_state()[name]["state"]
            assert old.keys() == new.keys()
            for key in old:
                assert th.equal(old[key]["exp_avg"], new[key]["exp_avg"]), (name, key)
        for name in ("num_timesteps", "_n_updates", "_episode_num"):
            assert getattr(trainer.model, name) == states[k][name] > 0, name
    assert model.saves_all_training_state
    model.close()


def test_callbacks_get_sb3_s_locals_logs_and_episode_buffer(tmp_path):
    from stable_baselines3.common.callbacks import LogEveryNTimesteps, StopTrainingOnMaxEpisodes

    stop = StopTrainingOnMaxEpisodes(max_episodes=10**6)
    model = tiny()
    model.learn(K * STEPS, callback=[LogEveryNTimesteps(n_steps=50), stop])
    assert stop.n_episodes == model._episode_num > 0
    assert len(model.ep_info_buffer) > 0
    assert "r" in model.ep_info_buffer[0] and "l" in model.ep_info_buffer[0]


def test_the_config_is_the_one_store_of_the_settings(tmp_path):
    model = AROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"), **{**TINY, "gamma": 0.95, "initial_state_mix": 0.5})
    config = model.config
    assert (config.batch_size, config.gamma, config.mix) == (32, 0.95, 0.5)
    assert config.net_arch == model.policy_kwargs["net_arch"] == model._policy_spec().net_arch == [16, 16]
    assert model.trainer_config() == config  # a constant learning rate: the config as it is
    # No attribute mirrors a setting: each is read from the config, on the class and on the model.
    for name in arosac_module._CONFIG_ARGUMENTS:
        assert not hasattr(AROSAC, name) and not hasattr(model, name), name
    properties = {name for name, value in vars(AROSAC).items() if isinstance(value, property)}
    assert properties == {"num_subtasks", "at_resumable_point", "replay_buffer"}
    model.save(tmp_path / "m.zip")
    assert AROSAC.load(tmp_path / "m.zip").config == config


def test_load_keyword_settings_land_in_the_config_checked(tmp_path):
    model = tiny(DAGGER, n_rollouts=0)
    model.save(tmp_path / "m.zip")
    # SB3's load(path, **kwargs) form: a setting given that way replaces the saved config's.
    loaded = DAGGER.load(
        tmp_path / "m.zip", batch_size=64, train_freq=[2, "step"], initial_state_mix=0.25, steps_per_iteration=7
    )
    assert (loaded.config.batch_size, loaded.config.train_freq, loaded.config.mix) == (64, (2, "step"), 0.25)
    assert loaded.trainer_config().batch_size == 64 and loaded.steps_per_iteration == 7  # a plain attribute as SB3
    assert dataclasses.replace(loaded.config, batch_size=32, train_freq=1, mix=0.75) == model.config
    assert not {"batch_size", "train_freq", "initial_state_mix"} & set(vars(loaded))
    assert DAGGER.load(tmp_path / "m.zip").config == model.config  # the file itself is unchanged
    for kwargs, match in [
        (dict(batch_size=0), "batch_size"),
        (dict(initial_state_mix=1.5), "initial_state_mix"),
        (dict(train_freq=(1, "close")), "train_freq"),
        (dict(precision="half"), "precision"),
        (dict(ent_coef="sometimes"), "ent_coef"),
    ]:
        with pytest.raises(ValueError, match=match):
            DAGGER.load(tmp_path / "m.zip", **kwargs)
    decaying = tiny(n_rollouts=0, ent_coef=0.1, ent_coef_decay=1e-3)
    decaying.save(tmp_path / "decaying.zip")
    with pytest.raises(ValueError, match="ent_coef_decay: a decay needs a fixed ent_coef"):
        AROSAC.load(tmp_path / "decaying.zip", ent_coef="auto")


def test_sb3_argument_forms():
    env = gym.make("RobustRooms-v0")
    assert AROSAC("MultiTaskPolicy", env, **TINY).policy_class is MultiTaskPolicy
    assert AROSAC.__init__.__defaults__ is not None and "auto" in AROSAC.__init__.__defaults__
    scheduled = AROSAC("MultiTaskPolicy", env, **{**TINY, "learning_rate": lambda progress: 1e-3 * progress})
    assert scheduled.trainer_config().learning_rate == pytest.approx(1e-3)
    assert AROSAC("MultiTaskPolicy", env, **{**TINY, "train_freq": (1, "episode")}).trainer_config().train_freq == (
        1,
        "episode",
    )
    with pytest.raises(TypeError, match="policy"):
        AROSAC("NotAPolicy", env)
    # The env first, without a policy, is not SB3's order.
    with pytest.raises(TypeError, match=r"policy must be .*SB3's order: AROSAC\('MultiTaskPolicy', env"):
        AROSAC(env, env, **TINY)
    with pytest.raises(TypeError, match="env"):
        AROSAC(env, **TINY)


# ---------------------------------------------------------------------------- the authors' conditions (issue 14)


def test_without_the_env_s_completion_bonus_the_subtask_mdps_pay_none():
    model = tiny(DAGGER, n_rollouts=0, env_completion_bonus=False)
    model.learn(K * STEPS)
    for trainer in resumed_trainers(model):
        assert get_multitask_env(trainer.mdp).completion_bonus == 0.0
    assert get_multitask_env(model.env.envs[0]).completion_bonus == RoomsEnv().completion_bonus  # the user's env
    model.close()


def test_entropy_decays_per_iteration_to_its_floor():
    model = tiny(n_rollouts=0, ent_coef=0.05, ent_coef_decay=0.01, min_ent_coef=0.03)
    model.learn(10**6, max_iterations=3)
    np.testing.assert_allclose(model.ent_coef_values, 0.03, rtol=1e-6)
    assert [r["subtasks"]["left"]["ent_coef"] for r in model.iteration_log] == pytest.approx([0.04, 0.03, 0.03])
    model.close()


def test_rollouts_can_stop_after_a_number_of_subtasks(monkeypatch):
    seen = []
    original = arosac_module.run_episodes

    def spy(policy, pool, requests, **kwargs):
        requests = list(requests)
        seen.extend(request.options for request in requests)
        return original(policy, pool, requests, **kwargs)

    monkeypatch.setattr(arosac_module, "run_episodes", spy)
    tiny(rollout_max_subtasks=5).learn(10**6, max_iterations=1)
    assert seen and all(options == {"max_subtasks": 5} for options in seen)


def test_replay_buffers_round_trip_through_the_workers(tmp_path):
    model = tiny(n_rollouts=0)
    assert model.replay_buffer is None
    model.learn(K * STEPS)
    before = model.replay_buffer.buffers
    assert [buffer.size() for buffer in before] == [STEPS] * K
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "buffers.pkl")
    model.close()
    loaded = AROSAC.load(tmp_path / "m.zip", env=gym.make("RobustRooms-v0"))
    loaded.load_replay_buffer(tmp_path / "buffers.pkl")  # kept until the workers start
    after = loaded.replay_buffer.buffers
    for old, new in zip(before, after):
        np.testing.assert_array_equal(old.observations[:STEPS], new.observations[:STEPS])
        np.testing.assert_array_equal(old.rewards[:STEPS], new.rewards[:STEPS])
    loaded.learn(K * STEPS, reset_num_timesteps=False)
    assert [buffer.size() for buffer in loaded.replay_buffer.buffers] == [2 * STEPS] * K
    with pytest.raises(ValueError, match="replay buffer file"):
        from stable_baselines3.common.save_util import save_to_pkl

        save_to_pkl(tmp_path / "wrong.pkl", [1, 2])
        loaded.load_replay_buffer(tmp_path / "wrong.pkl")
    loaded.close()


WORKERS_THEN_WAIT = """
import sys, time
import gymnasium as gym
import robust_options
from robust_options.algos import AROSAC
model = AROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"), backend="process", n_workers=2, seed=0, {options})
model.learn(10**6, max_iterations=1)
print(" ".join(str(pid) for executor in model._backend.executors for pid in executor._processes), flush=True)
time.sleep(600)
"""


def test_process_workers_end_when_the_training_process_is_killed():
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    options = ", ".join(f"{key}={value!r}" for key, value in TINY.items() if key not in ("backend", "seed"))
    src = str(Path(__file__).resolve().parents[1] / "src")
    process = subprocess.Popen(
        [sys.executable, "-c", WORKERS_THEN_WAIT.format(options=options)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": src},
    )
    try:
        workers = [int(pid) for pid in process.stdout.readline().split()]
        assert len(workers) == 2, workers
        process.send_signal(signal.SIGKILL)  # no finalizer runs, no executor is shut down
        process.wait(timeout=60)

        def alive(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            with open(f"/proc/{pid}/stat") as handle:  # a zombie is dead, waiting to be reaped
                return handle.read().split(") ")[1][0] != "Z"

        deadline = time.monotonic() + 30
        while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        # Before: each stayed, about 300 MB, waiting on its call queue for ever.
        assert not any(alive(pid) for pid in workers)
    finally:
        process.kill()

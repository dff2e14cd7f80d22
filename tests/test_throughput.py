"""Throughput levers of ROSAC keep the arithmetic: split first layers, bfloat16, the per-subtask schedule."""

from __future__ import annotations

import dataclasses
import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import robust_options  # noqa: F401
from robust_options.algos import ROSAC, ROSAC_a, default_threads
from robust_options.algos.common import _fast, optim
from robust_options.algos.common._fast import _WideLinear
from robust_options.algos.common.device import fast_bf16_available, resolve_precision
from robust_options.algos.common.networks import StackedLinear, StackedMLP
from robust_options.algos.common.optim import clear_gradients
from robust_options.algos.rosac import policies
from robust_options.algos.rosac.policies import MultiTaskCritic
from test_rosac import hand_batch, known_value, small_rosac


def reference_critic(critic: MultiTaskCritic, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """The critic as one MLP over ``[features, actions]``, copied per critic (the formulation before the split)."""
    x = th.cat([features, actions], dim=-1)
    k, n, d = x.shape
    x = x.unsqueeze(0).expand(critic.n_critics, k, n, d).reshape(critic.n_critics * k, n, d)
    return critic.q_networks(x).view(critic.n_critics, k, n)


@pytest.mark.parametrize("features_dim", [2, 1081])
def test_split_first_layer_gives_the_same_outputs_and_gradients_in_float32(features_dim, monkeypatch):
    monkeypatch.setattr(MultiTaskCritic, "narrow_features", 0)  # the split at every width
    th.manual_seed(0)
    critic = MultiTaskCritic(5, features_dim, 2, [32, 32], th.nn.ReLU, n_critics=2)
    features = th.rand(5, 17, features_dim)
    actions = (th.rand(5, 17, 2) * 2 - 1).requires_grad_(True)
    weights = th.randn(2, 5, 17)

    outputs, gradients = [], []
    for forward in (critic.forward, lambda f, a: reference_critic(critic, f, a)):
        critic.zero_grad()
        actions.grad = None
        q = forward(features, actions)
        (q * weights).sum().backward()
        outputs.append(q.detach())
        gradients.append([p.grad.clone() for p in critic.parameters()] + [actions.grad.clone()])
    th.testing.assert_close(outputs[0], outputs[1], rtol=0, atol=1e-6)
    for split, reference in zip(*gradients):
        scale = max(1.0, reference.abs().max().item())
        th.testing.assert_close(split, reference, rtol=0, atol=1e-6 * scale)


def test_narrow_observations_take_one_product_over_state_and_action(monkeypatch):
    """Up to narrow_features features the critics multiply [s, a] at once (the reference formula); wider, the split."""
    splits = []  # the feature width of every call of the split
    split = policies.wide_linear

    def counted(layer, features, *args, **kwargs):
        splits.append(features.shape[-1])
        return split(layer, features, *args, **kwargs)

    monkeypatch.setattr(policies, "wide_linear", counted)
    th.manual_seed(0)
    for features_dim in (2, MultiTaskCritic.narrow_features, MultiTaskCritic.narrow_features + 1, 1081):
        critic = MultiTaskCritic(3, features_dim, 2, [16], th.nn.ReLU, n_critics=2)
        features, actions = th.rand(3, 9, features_dim), th.rand(3, 9, 2)
        th.testing.assert_close(critic(features, actions), reference_critic(critic, features, actions))
    assert splits == [MultiTaskCritic.narrow_features + 1, 1081]
    # In bfloat16 the split multiplies the observation part alone in bf16: it is taken at any width.
    critic.q_networks.first_layer().compute_dtype = th.bfloat16
    critic(th.rand(3, 9, 1081).to(th.bfloat16), actions)
    narrow = MultiTaskCritic(3, 2, 2, [16], th.nn.ReLU, n_critics=2)
    narrow.q_networks.first_layer().compute_dtype = th.bfloat16
    narrow(th.rand(3, 9, 2).to(th.bfloat16), actions)
    assert splits[2:] == [1081, 2]


def test_wide_linear_gradients_pass_gradcheck_in_float64():
    th.manual_seed(1)
    layer = StackedLinear(6, 4 + 2, 3).double()  # R = 2 blocks of K = 3 stacks, d = 4, A = 2
    x = th.randn(3, 5, 4, dtype=th.float64, requires_grad=True)
    a = th.randn(3, 5, 2, dtype=th.float64, requires_grad=True)
    weight = layer.weight.detach().clone().requires_grad_(True)
    bias = layer.bias.detach().clone().requires_grad_(True)
    assert th.autograd.gradcheck(lambda x, a, w, b: _WideLinear.apply(x, a, w, b, w.detach(), 2), (x, a, weight, bias))
    # And its value is the per-block linear layer.
    out = _WideLinear.apply(x, a, weight, bias, weight.detach(), 2)
    xa = th.cat([x, a], -1).repeat(2, 1, 1)
    th.testing.assert_close(out, th.baddbmm(bias, xa, weight))


@pytest.mark.parametrize("activation", [th.nn.ReLU, th.nn.Tanh, th.nn.ELU])
def test_stacked_mlp_runs_its_layers_as_nn_sequential_does(activation):
    """The MLP runs its layers itself (no module calls: Rooms' updates are per-call bound), from any layer on."""
    th.manual_seed(0)
    mlp = StackedMLP(3, 4, [8, 8], 1, activation)
    x = th.randn(3, 5, 4)
    for start in range(len(mlp.net)):
        hidden = mlp.net[:start](x).detach().requires_grad_(True)
        results = []
        for forward in (functools.partial(mlp, start=start), mlp.net[start:]):
            mlp.zero_grad()
            hidden.grad = None
            out = forward(hidden)
            out.sum().backward()
            results.append(
                [out.detach(), hidden.grad.clone(), *(p.grad.clone() for p in mlp.parameters() if p.grad is not None)]
            )
        assert len(results[0]) == len(results[1])
        for ours, sequential in zip(*results):
            th.testing.assert_close(ours, sequential, rtol=0, atol=0)


def test_clear_gradients_and_the_policy_device_are_what_torch_and_sb3_give():
    from stable_baselines3.common.policies import BaseModel

    model = small_rosac()
    policy = model.policy
    assert policy.device == BaseModel.device.fget(policy) == th.device("cpu")
    optimizer = policy.critic.optimizer
    optimizer.add_param_group({"params": [th.nn.Parameter(th.ones(2))]})
    for group in optimizer.param_groups:
        for param in group["params"]:
            param.grad = th.ones_like(param)
    clear_gradients(optimizer)
    assert all(param.grad is None for group in optimizer.param_groups for param in group["params"])


def f110_model(precision: str, **kwargs) -> ROSAC:
    with warnings.catch_warnings():  # bf16 is emulated (and warns) on CPUs without it
        warnings.simplefilter("ignore")
        return ROSAC("MultiTaskPolicy", "RobustF110-v0", learning_starts=150, seed=0, precision=precision, **kwargs)


def test_bf16_robust_target_stays_within_tolerance_of_fp32():
    """On a fixed F1/10th batch (1,081 LiDAR inputs), bf16 first layers move the target by < 2% of its scale."""
    fp32 = f110_model("fp32")
    fp32.learn(300)
    bf16 = f110_model("bf16")
    bf16.policy.load_state_dict(fp32.policy.state_dict())
    np.random.seed(0)  # noqa: NPY002
    batch = fp32.replay_buffer.sample_subtasks(64)
    # Random driving seldom completes a segment: mark 12 rows completing, with LiDAR scans from
    # the buffer as their candidates, so that the jump branch (min over candidates) is exercised.
    k = fp32.num_subtasks
    index = th.arange(0, 12 * 26, 26)
    scans = th.as_tensor(fp32.replay_buffer.observations[np.arange(12 * k) * 7 % 300]).view(12, k, -1)
    allowed = th.ones(12, k, dtype=th.bool)
    allowed[::3, 1:3] = False
    completed = th.zeros(batch.rewards.numel(), dtype=th.bool)
    completed[index] = True
    batch = dataclasses.replace(
        batch,
        completed=completed.view_as(batch.rewards),
        completed_index=index,
        candidate_observations=scans,
        candidate_allowed=allowed,
    )
    targets = []
    for model in (fp32, bf16):
        model.policy.set_training_mode(True)
        th.manual_seed(0)  # the same sampled actions a~
        targets.append(model.robust_target(batch, model.ent_coef_values()))
    assert bf16.policy.precision == "bf16" and fp32.policy.precision == "fp32"
    difference = (targets[1] - targets[0]).abs().max().item()
    scale = targets[0].abs().max().item()
    assert difference <= 0.02 * scale
    assert difference > 0  # bf16 was really used


def test_bf16_first_layers_multiply_by_the_current_weights_after_every_update():
    """Fused Adam and SB3's polyak_update write the weights without bumping their version counters,
    which the bfloat16 casts are keyed on; the casts must follow every update all the same (they
    once stayed at the initial weights, and bf16 ROSAC never learnt F1/10th)."""
    model = f110_model("bf16", batch_size=16, buffer_size=1_000, policy_kwargs=dict(net_arch=[16, 16]))
    initial = [layer.weight.detach().clone() for layer in model.policy.first_layers()]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(200)  # 50 gradient steps
    model.policy.set_training_mode(True)
    layers = model.policy.first_layers()
    assert len(layers) == 3 and all(layer.compute_dtype == th.bfloat16 for layer in layers)
    for layer, start in zip(layers, initial, strict=True):
        assert not th.equal(layer.weight, start)  # actor, critics and targets all moved
        th.testing.assert_close(layer.compute_weight(), layer.weight.detach().to(th.bfloat16), rtol=0, atol=0)
    model.policy.set_training_mode(False)


class TrackedReLU(th.nn.ReLU):
    """A module with its own ``train``, as a user's dropout-like layer would have."""

    calls: list[bool] = []

    def train(self, mode: bool = True):
        TrackedReLU.calls.append(mode)
        return super().train(mode)


def test_the_mode_switch_sets_the_flags_module_train_sets_and_respects_custom_train():
    policy = small_rosac(precision="bf16").policy
    for mode in (True, False, True, False):
        policy.set_training_mode(mode)
        assert all(m.training == mode for m in (policy, *policy.actor.modules(), *policy.critic.modules()))
        assert not any(m.training for m in policy.critic_target.modules())  # the target stays in evaluation
        assert all(layer.compute_dtype == (th.bfloat16 if mode else None) for layer in policy.first_layers())
    # A module that overrides train() is switched through nn.Module.train, so its own code runs.
    TrackedReLU.calls.clear()
    custom = small_rosac(policy_kwargs=dict(net_arch=[16, 16], activation_fn=TrackedReLU)).policy
    TrackedReLU.calls.clear()
    custom.set_training_mode(True)
    assert True in TrackedReLU.calls
    assert all(m.training for m in custom.critic.modules())
    assert not any(m.training for m in custom.critic_target.modules())


def test_polyak_update_is_sb3_s_average_and_moves_the_version_counters():
    from stable_baselines3.common.utils import polyak_update

    model = small_rosac(tau=0.05)
    critic, target = list(model.critic.parameters()), list(model.critic_target.parameters())
    with th.no_grad():
        for param in critic:
            param.add_(th.randn_like(param))
    expected = [t.detach().clone() for t in target]
    polyak_update(critic, expected, 0.05)
    versions = [t._version for t in target]
    model._update_target(critic, target)
    for got, want in zip(target, expected, strict=True):
        th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
    assert all(t._version > v for t, v in zip(target, versions, strict=True))


def test_bf16_trained_model_saves_and_loads_with_identical_predictions(tmp_path):
    model = small_rosac(precision="bf16")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(300)
        model.save(tmp_path / "model")
        loaded = ROSAC.load(tmp_path / "model", device="cpu")
    assert loaded.precision == "bf16" and loaded.policy.precision == "bf16"
    obs = {
        "observation": np.random.default_rng(0).uniform(-0.6, 0.6, (9, 2)).astype(np.float32),
        "subtask": np.array([0, 1, 2] * 3),
    }
    for deterministic in (True, False):
        th.manual_seed(3)
        a = model.predict(obs, deterministic=deterministic)[0]
        th.manual_seed(3)
        b = loaded.predict(obs, deterministic=deterministic)[0]
        np.testing.assert_array_equal(a, b)


def test_precision_arguments():
    with pytest.raises(ValueError, match="precision"):
        small_rosac(precision="fp16")
    assert resolve_precision("auto", "cpu", 2) == "fp32"  # Rooms: too narrow for bf16 to pay
    assert resolve_precision("auto", "cpu", 1081) == ("bf16" if fast_bf16_available("cpu") else "fp32")
    assert resolve_precision("fp32", "cpu", 1081) == "fp32"
    # The default: "auto", fp32 on Rooms' 2 features.
    assert small_rosac().precision == "auto" and small_rosac().policy.precision == "fp32"
    with pytest.raises(ValueError, match="net_arch"):
        small_rosac(precision="bf16", policy_kwargs=dict(net_arch=[]))
    assert default_threads() >= 1


class Recorder(BaseCallback):
    """Per env step: num_timesteps, rows collected per subtask, updates per subtask, the subtask acted in."""

    def __init__(self) -> None:
        super().__init__()
        self.log: list[tuple[int, np.ndarray, np.ndarray]] = []

    def _on_step(self) -> bool:
        model = self.model
        self.log.append(
            (model.num_timesteps, model.replay_buffer.rows_collected(), model.subtask_updates.copy())  # type: ignore[attr-defined]
        )
        return True


def test_per_subtask_schedule_updates_each_ready_subtask_once_per_k_steps():
    starts = 120
    model = small_rosac(update_schedule="per_subtask", learning_starts=starts)
    recorder = Recorder()
    model.learn(900, callback=recorder)
    k = model.num_subtasks
    updates = np.array([u for _, _, u in recorder.log])
    rows = np.array([r for _, r, _ in recorder.log])
    # Between the env step that first makes subtask j ready and the end, j was updated exactly
    # once per K env steps (SB3 calls train() after each step's callback, so an update shows in
    # the next step's record), and never before.
    for j in range(k):
        ready_at = int(np.argmax(rows[:, j] >= starts))
        assert rows[ready_at, j] >= starts
        assert (updates[: ready_at + 1, j] == 0).all()
        steps = np.diff(updates[ready_at:, j])
        assert set(steps.tolist()) <= {0, 1}
        gaps = np.diff(np.flatnonzero(steps))
        assert len(gaps) > 20 and (gaps == k).all()
    # Every update updates every ready subtask: the total equals SB3's gradient steps / K.
    assert model._n_updates == model.subtask_updates.max()


def test_per_subtask_schedule_acts_at_random_until_the_subtask_has_its_rows(monkeypatch):
    starts = 150
    model = small_rosac(update_schedule="per_subtask", learning_starts=starts)
    sentinel = np.array([0.123, -0.456], dtype=np.float32)
    monkeypatch.setattr(model.action_space, "sample", lambda: sentinel.copy())
    model.learn(800)
    buffer = model.replay_buffer
    for j in range(model.num_subtasks):
        own = np.flatnonzero(buffer.subtasks[: buffer.size()] == j)  # in insertion order (no wrap)
        random = np.all(np.isclose(buffer.actions[own], model.policy.scale_action(sentinel)), axis=1)
        assert random[:starts].all()
        assert not random[starts:].any()


def test_every_step_schedule_is_unchanged_by_the_new_arguments():
    a = small_rosac()
    a.learn(250)  # the buffer samples from the global generator: build and train one model at a time
    b = small_rosac(update_schedule="every_step", precision="fp32")
    b.learn(250)
    assert all(th.equal(p, q) for p, q in zip(a.policy.parameters(), b.policy.parameters()))
    assert (a.subtask_updates == a._n_updates).all()
    with pytest.raises(ValueError, match="update_schedule"):
        small_rosac(update_schedule="round")


def test_rosac_a_uniform_next_value_takes_one_allowed_candidate(monkeypatch):
    model = ROSAC_a("MultiTaskPolicy", "RobustRooms-v0", next_value="uniform", learning_starts=10, seed=0)
    assert model.adversary_epsilon == 1.0 and model.next_value == "uniform"
    batch = hand_batch()
    ent = th.tensor([0.1, 0.2, 0.3])
    monkeypatch.setattr(model.policy, "soft_value", lambda features, ent_coef, **kw: known_value(features, ent_coef))
    gamma = model.gamma
    candidates = known_value(batch.candidate_observations.transpose(0, 1), ent)  # (K, M): V(candidate k, k)
    rows = batch.completed_index.numpy()
    seen = [set() for _ in rows]
    th.manual_seed(0)
    for _ in range(200):
        target = model.robust_target(batch, ent).reshape(-1).numpy()
        for m, row in enumerate(rows):
            k, b = divmod(int(row), batch.rewards.shape[1])
            r, done = batch.rewards[k, b].item(), batch.terminals[k, b].item()
            options = r + gamma * (1 - done) * candidates[:, m].numpy()
            match = np.flatnonzero(np.isclose(options, target[row], atol=1e-5))
            assert len(match) >= 1
            seen[m].update(match.tolist())
    for m in range(len(rows)):
        assert seen[m] == set(np.flatnonzero(batch.candidate_allowed[m].numpy()).tolist())


def test_rosac_a_defaults_to_the_min_target_and_validates():
    model = ROSAC_a("MultiTaskPolicy", "RobustRooms-v0", learning_starts=10, seed=0)
    assert model.next_value == "min"
    with pytest.raises(ValueError, match="next_value"):
        ROSAC_a("MultiTaskPolicy", "RobustRooms-v0", next_value="max")


def test_rosac_a_next_value_survives_save_and_load(tmp_path):
    model = ROSAC_a("MultiTaskPolicy", gym.make("RobustRooms-v0"), next_value="uniform", learning_starts=10)
    model.save(tmp_path / "a")
    assert ROSAC_a.load(tmp_path / "a").next_value == "uniform"


def test_one_output_column_is_the_batched_product_forward_and_backward():
    """The critics' last layer (one output) multiplies and sums instead of baddbmm: the same numbers."""
    th.manual_seed(0)
    layer = StackedLinear(6, 64, 1)
    x = th.randn(6, 37, 64, requires_grad=True)
    out = layer(x)
    grad = th.randn_like(out)
    out.backward(grad)
    got = [out.detach(), x.grad, layer.weight.grad, layer.bias.grad]
    x_ref = x.detach().clone().requires_grad_(True)
    weight, bias = (p.detach().clone().requires_grad_(True) for p in (layer.weight, layer.bias))
    ref = th.baddbmm(bias, x_ref, weight)
    ref.backward(grad)
    for ours, want in zip(got, [ref.detach(), x_ref.grad, weight.grad, bias.grad], strict=True):
        assert ours.shape == want.shape
        th.testing.assert_close(ours, want, rtol=1e-5, atol=1e-6)


def adam_pair(**options) -> tuple[list[th.nn.Parameter], th.optim.Optimizer, list[th.nn.Parameter], th.optim.Optimizer]:
    th.manual_seed(0)
    shapes = [(3, 4, 8), (3, 1, 8), (3, 8, 1)]
    ours = [th.nn.Parameter(th.randn(*shape)) for shape in shapes]
    theirs = [th.nn.Parameter(p.detach().clone()) for p in ours]
    return ours, th.optim.Adam(ours, lr=1e-2, **options), theirs, th.optim.Adam(theirs, lr=1e-2, **options)


@pytest.mark.parametrize("weight_decay", [0.0, 0.1])
def test_adam_step_is_torch_s_fused_adam_bit_for_bit(weight_decay):
    """adam_step calls the kernel of Adam(fused=True) itself: parameters and state as optimizer.step() leaves them."""
    ours, optimizer, theirs, reference = adam_pair(fused=True, weight_decay=weight_decay)
    hook_calls = []
    optimizer.register_step_post_hook(lambda opt, args, kwargs: hook_calls.append(opt))
    taken = []
    original = _fast._fused_adam_arguments
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(
            _fast, "_fused_adam_arguments", lambda opt: taken.append(original(opt) is not None) or original(opt)
        )
        for step in range(6):
            if step == 3:  # SB3 sets the learning rate of every group before each update
                for opt in (optimizer, reference):
                    opt.param_groups[0]["lr"] = 3e-3
            grads = [th.randn_like(p) for p in ours]
            for params, grad in ((ours, grads), (theirs, grads)):
                for param, g in zip(params, grad, strict=True):
                    param.grad = g.clone()
            optim.adam_step(optimizer)
            reference.step()
    assert taken == [False] + [True] * 5  # the first step initialises the state through torch
    assert len(hook_calls) == 6  # the post-hooks (the policy's bf16 cast invalidation) always run
    for param, want in zip(ours, theirs, strict=True):
        assert th.equal(param, want)
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert th.equal(optimizer.state[param][key], reference.state[want][key])


@pytest.mark.parametrize(
    "options",
    [dict(fused=False), dict(foreach=True), dict(fused=True, amsgrad=True), dict(fused=True, maximize=True)],
)
def test_adam_step_leaves_every_other_adam_to_optimizer_step(options):
    ours, optimizer, theirs, reference = adam_pair(**options)
    for _ in range(3):
        for params in (ours, theirs):
            for param in params:
                param.grad = th.ones_like(param)
        optim.adam_step(optimizer)
        reference.step()
        assert _fast._fused_adam_arguments(optimizer) is None
    for param, want in zip(ours, theirs, strict=True):
        assert th.equal(param, want)


def test_adam_step_takes_optimizer_step_for_pre_hooks_schedulers_and_missing_gradients():
    ours, optimizer, _, _ = adam_pair(fused=True)
    for param in ours:
        param.grad = th.ones_like(param)
    optimizer.step()  # state initialised: the kernel path applies
    assert _fast._fused_adam_arguments(optimizer) is not None
    handle = optimizer.register_step_pre_hook(lambda opt, args, kwargs: None)
    assert _fast._fused_adam_arguments(optimizer) is None
    handle.remove()
    ours[1].grad = None
    assert _fast._fused_adam_arguments(optimizer) is None
    ours[1].grad = th.ones_like(ours[1])
    th.optim.lr_scheduler.StepLR(optimizer, step_size=1)  # wraps optimizer.step to count its calls
    assert _fast._fused_adam_arguments(optimizer) is None
    assert _fast._fused_adam_arguments(th.optim.SGD(ours, lr=0.1)) is None


def test_rosac_trains_bit_for_bit_as_with_optimizer_step(monkeypatch):
    """ROSAC's updates through adam_step end where optimizer.step() would have taken them."""
    import robust_options.algos.rosac.rosac as rosac_module

    lean = small_rosac(learning_starts=50)
    lean.learn(200)
    monkeypatch.setattr(rosac_module, "adam_step", lambda optimizer: optimizer.step())
    plain = small_rosac(learning_starts=50)
    plain.learn(200)
    ours, theirs = lean.policy.state_dict(), plain.policy.state_dict()
    assert ours.keys() == theirs.keys() and all(th.equal(ours[key], theirs[key]) for key in ours)


def vec_observations(model: ROSAC, steps: int = 20) -> list[dict[str, np.ndarray]]:
    env = model.get_env()
    observations = [env.reset()]
    for _ in range(steps):
        observations.append(env.step(np.stack([env.action_space.sample() for _ in range(env.num_envs)]))[0])
    return observations


@pytest.mark.parametrize("deterministic", [True, False])
def test_policy_predict_on_a_vec_env_batch_gives_sb3_s_actions(deterministic):
    """The policy's short path for a VecEnv's batch returns what SB3's BasePolicy.predict returns."""
    from stable_baselines3.common.policies import BasePolicy

    model = small_rosac()
    model.learn(150)
    policy = model.policy
    for observation in vec_observations(model):
        assert policy._vectorized_batch(observation) is not None
        th.manual_seed(1)
        ours, _ = policy.predict(observation, deterministic=deterministic)
        th.manual_seed(1)
        theirs, _ = BasePolicy.predict(policy, observation, deterministic=deterministic)
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape == (1, 2)
        np.testing.assert_array_equal(ours, theirs)
    # Several rows with different subtasks, each from its own subtask's actor.
    rows = np.random.default_rng(0).uniform(-1, 1, (5, 2)).astype(np.float32)
    batch = {"observation": rows, "subtask": np.array([2, 0, 1, 1, 0])}
    th.manual_seed(2)
    ours, _ = policy.predict(batch, deterministic=deterministic)
    th.manual_seed(2)
    theirs, _ = BasePolicy.predict(policy, batch, deterministic=deterministic)
    np.testing.assert_array_equal(ours, theirs)


def test_policy_predict_leaves_single_observations_and_bad_input_to_sb3():
    policy = small_rosac().policy
    single = {"observation": np.zeros(2, dtype=np.float32), "subtask": np.int64(1)}
    assert policy._vectorized_batch(single) is None
    action, _ = policy.predict(single, deterministic=True)
    assert action.shape == (2,)  # SB3 removes the batch dimension it added
    for bad in (
        {"observation": np.zeros((1, 2), dtype=np.float32), "subtask": np.array([3])},  # no subtask 3
        {"observation": np.zeros((1, 2), dtype=np.float32), "subtask": np.array([-1])},
    ):
        assert policy._vectorized_batch(bad) is None
        with pytest.raises(ValueError, match="subtask"):
            policy.predict(bad)
    two_rows, one_subtask = np.zeros((2, 2)), np.array([0])
    assert policy._vectorized_batch({"observation": two_rows, "subtask": one_subtask}) is None
    float_subtask = np.array([0.0])
    assert policy._vectorized_batch({"observation": np.zeros((1, 2)), "subtask": float_subtask}) is None


def test_the_mode_switch_repeats_nothing_but_restores_flags_changed_behind_its_back():
    policy = small_rosac(precision="bf16").policy
    policy.set_training_mode(True)
    policy.actor.eval()  # a user's change, not through set_training_mode
    policy.set_training_mode(True)
    assert policy.actor.training and all(m.training for m in policy.actor.modules())
    policy.set_training_mode(True)
    assert all(layer.compute_dtype == th.bfloat16 for layer in policy.first_layers())
    policy.set_precision("fp32")  # a new precision is applied though the mode is the same
    assert all(layer.compute_dtype is None for layer in policy.first_layers())
    policy.set_training_mode(False)
    assert not policy.training and not policy.critic.training

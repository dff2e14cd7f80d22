"""The fast path (``algos/common/_fast.py``) against the plain path of public torch and SB3 calls.

One comparison per trick on small real inputs, then whole training runs: ROSAC on Rooms and
F1/10th, AROSAC's SubtaskSAC. Bit for bit wherever the two compute the same operations; where
they do not, the tolerance and its reason are stated beside the assertion. Then the switch, the
fallback where torch lacks an internal, and the source check that no internal is used elsewhere.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.utils import polyak_update

import robust_options
from robust_options.algos import ROSAC, fast_path_enabled, set_fast_path
from robust_options.algos.arosac.subtask_training import SubtaskSAC
from robust_options.algos.baselines.paired import StackedAdam
from robust_options.algos.common import _fast, optim
from robust_options.algos.common.networks import StackedLinear, StackedMLP, wide_linear
from robust_options.envs.wrappers import SubtaskMDP
from test_rosac import small_rosac

SOURCE = Path(robust_options.__file__).resolve().parent


@pytest.fixture(autouse=True)
def switch_restored(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Each test starts with no fallback warned yet and leaves the switch (and its variable) as it found them."""
    monkeypatch.setattr(_fast, "_warned", set())
    monkeypatch.setenv(_fast.ENVIRONMENT_VARIABLE, "1" if fast_path_enabled() else "0")
    before = fast_path_enabled()
    yield
    set_fast_path(before)


@contextlib.contextmanager
def fast_path(enabled: bool) -> Iterator[None]:
    before = fast_path_enabled()
    set_fast_path(enabled)
    try:
        yield
    finally:
        set_fast_path(before)


def on_both_paths(function, *args, **kwargs) -> tuple:
    """``function`` on the fast path, then on the plain path."""
    results = []
    for enabled in (True, False):
        with fast_path(enabled):
            results.append(function(*args, **kwargs))
    return tuple(results)


def assert_identical(ours: list[th.Tensor], theirs: list[th.Tensor]) -> None:
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape and th.equal(a, b)


def state_equal(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[key], b[key]) for key in a)


# ---------------------------------------------------------------------------------------- the switch


def test_the_switch_turns_the_fast_path_off_and_on_and_sets_its_variable():
    set_fast_path(False)
    assert not fast_path_enabled() and os.environ[_fast.ENVIRONMENT_VARIABLE] == "0"
    set_fast_path(True)
    assert fast_path_enabled() and os.environ[_fast.ENVIRONMENT_VARIABLE] == "1"
    with pytest.raises(TypeError, match="enabled must be a bool"):
        set_fast_path(1)  # type: ignore[arg-type]


@pytest.mark.parametrize(("value", "enabled"), [("0", False), ("off", False), ("1", True), ("", True)])
def test_the_environment_variable_sets_the_switch_at_import(value, enabled):
    code = "import robust_options.algos as algos; print(algos.fast_path_enabled())"
    environment = {**os.environ, _fast.ENVIRONMENT_VARIABLE: value}
    result = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True, check=True)
    assert result.stdout.strip() == str(enabled)


def test_a_bad_environment_variable_is_refused_naming_it():
    code = "import robust_options.algos as algos; algos.fast_path_enabled()"
    environment = {**os.environ, _fast.ENVIRONMENT_VARIABLE: "maybe"}
    result = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True)
    assert result.returncode != 0
    assert "ValueError: ROBUST_OPTIONS_FAST_PATH must be one of" in result.stderr and "'maybe'" in result.stderr


# ---------------------------------------------------------------------------------------- one trick at a time


def adam_run(fused: bool = True) -> list[th.Tensor]:
    """Parameters and Adam's state after six steps (the learning rate changed once, as SB3 does)."""
    th.manual_seed(0)
    params = [th.nn.Parameter(th.randn(*shape)) for shape in [(3, 4, 8), (3, 1, 8), (3, 8, 1)]]
    optimizer = th.optim.Adam(params, lr=1e-2, fused=fused)
    for step in range(6):
        if step == 3:
            optimizer.param_groups[0]["lr"] = 3e-3
        for param in params:
            param.grad = th.randn_like(param)
        optim.adam_step(optimizer)
    states = [optimizer.state[p][key] for p in params for key in ("step", "exp_avg", "exp_avg_sq")]
    return [p.detach() for p in params] + states


def test_adam_step_is_optimizer_step_bit_for_bit():
    fast, plain = on_both_paths(adam_run)
    assert_identical(fast, plain)


def test_clear_gradients_sets_every_gradient_to_none_on_both_paths():
    def cleared() -> list[bool]:
        params = [th.nn.Parameter(th.ones(2)), th.nn.Parameter(th.ones(3))]
        optimizer = th.optim.Adam(params[:1], lr=0.1)
        optimizer.add_param_group({"params": params[1:]})
        for param in params:
            param.grad = th.ones_like(param)
        optim.clear_gradients(optimizer)
        return [param.grad is None for param in params]

    assert on_both_paths(cleared) == ([True, True], [True, True])


def stacked_layer(stacks: int, in_features: int, dtype: th.dtype | None) -> StackedLinear:
    th.manual_seed(0)
    layer = StackedLinear(stacks, in_features, 8)
    layer.compute_dtype = dtype
    return layer


def test_the_bf16_weight_cast_gives_the_plain_cast_and_follows_every_write():
    """The fast path casts once per weight version; the plain path at every call: the same bfloat16 numbers."""

    def forward_and_backward() -> list[th.Tensor]:
        layer = stacked_layer(3, 37, th.bfloat16)
        x = th.randn(3, 11, 37).to(th.bfloat16)
        out = layer(x)  # the actor's first layer in bf16: wide_linear with one block, no actions
        out.backward(th.randn_like(out))
        return [out.detach(), layer.weight.grad, layer.bias.grad, layer.compute_weight().detach()]

    fast, plain = on_both_paths(forward_and_backward)
    assert_identical(fast, plain)

    layer = stacked_layer(3, 37, th.bfloat16)
    for reported in (True, False):
        before = layer.compute_weight().clone()
        with th.no_grad():
            if reported:  # through .data, which no version counter sees, then reported
                layer.weight.data.add_(1.0)
                _fast.weights_written([layer.weight])
            else:  # in place on the parameter: its version counter moves by itself
                layer.weight.mul_(0.5)
        assert not th.equal(layer.compute_weight(), before)
        assert th.equal(layer.compute_weight(), layer.weight.detach().to(th.bfloat16))
    # A cast made before a switch is not reused after it, whatever was written in between.
    layer.compute_weight()
    with fast_path(False):
        layer.weight.data.mul_(2.0)  # nothing reported: the plain path needs no report
    assert th.equal(layer.compute_weight(), layer.weight.detach().to(th.bfloat16))


@pytest.mark.parametrize("dtype", [None, th.bfloat16])
@pytest.mark.parametrize(("repeats", "action_dim"), [(1, 0), (2, 2), (3, 4)])
def test_the_wide_first_layer_is_its_plain_product_bit_for_bit(dtype, repeats, action_dim):
    """The hand-written autograd function against bmm/baddbmm on the inputs repeated per critic."""

    def forward_and_backward() -> list[th.Tensor]:
        layer = stacked_layer(repeats * 3, 37 + action_dim, dtype)
        # The input gradient is compared in float32 only: in bf16 the plain path sums the critics'
        # input gradients in one reduction, the fast one critic by critic, so they round apart. No
        # training needs it (features carry no gradient).
        x = th.randn(3, 11, 37, requires_grad=dtype is None)
        actions = th.randn(3, 11, action_dim, requires_grad=True) if action_dim else None
        out = wide_linear(layer, x if dtype is None else x.to(dtype), actions, repeats)
        out.backward(th.randn_like(out))
        grads = [tensor.grad for tensor in (x, actions) if tensor is not None and tensor.requires_grad]
        return [out.detach(), layer.weight.grad, layer.bias.grad, *grads]

    fast, plain = on_both_paths(forward_and_backward)
    assert_identical(fast, plain)


@pytest.mark.parametrize(("activation", "layer_norm"), [(th.nn.ReLU, True), (th.nn.Tanh, False), (th.nn.ELU, False)])
def test_the_stacked_mlp_runs_as_its_sequential_bit_for_bit(activation, layer_norm):
    def forward_and_backward() -> list[th.Tensor]:
        th.manual_seed(0)
        mlp = StackedMLP(3, 4, [8, 8], 1, activation, layer_norm=layer_norm)
        assert mlp.first_layer() is mlp.net[0]
        results = []
        for start in range(len(mlp.net)):
            mlp.zero_grad()
            hidden = mlp.net[:start](th.randn(3, 5, 4)).detach().requires_grad_(True)
            out = mlp(hidden, start=start)
            out.sum().backward()
            results += [out.detach(), hidden.grad, *(p.grad for p in mlp.parameters() if p.grad is not None)]
        return results

    fast, plain = on_both_paths(forward_and_backward)
    assert_identical(fast, plain)
    with fast_path(False):
        assert StackedMLP(3, 4, [], None, activation).first_layer() is None
    assert StackedMLP(3, 4, [], None, activation).first_layer() is None


def test_the_mode_switch_sets_the_flags_module_train_sets():
    def flags() -> list[tuple[bool, ...]]:
        policy = small_rosac(precision="bf16", policy_kwargs=dict(net_arch=[8])).policy
        seen = []
        for mode in (True, False, True, True, False):
            policy.set_training_mode(mode)
            seen.append(tuple(module.training for module in policy.modules()))
            seen.append(tuple(layer.compute_dtype == th.bfloat16 for layer in policy.first_layers()))
        return seen

    fast, plain = on_both_paths(flags)
    assert fast == plain


def target_pair(tau_seed: int = 0) -> tuple[list[th.Tensor], list[th.Tensor]]:
    th.manual_seed(tau_seed)
    online = [th.nn.Parameter(th.randn(6, 16, 16)), th.nn.Parameter(th.randn(6, 1, 16))]
    return online, [th.nn.Parameter(p.detach() + th.randn_like(p)) for p in online]


def test_rosac_s_polyak_lerp_is_sb3_s_average_to_rounding():
    model = small_rosac(tau=0.05)
    fast, plain = [], []
    for enabled, result in ((True, fast), (False, plain)):
        online, target = target_pair()
        with fast_path(enabled):
            versions = [t._version for t in target]
            model._update_target(online, target)
        if enabled:  # the fast path's weight casts see the write (the plain path keeps none)
            assert all(t._version > v for t, v in zip(target, versions, strict=True))
        result += [t.detach() for t in target]
    # A lerp, t + tau (p - t), and SB3's (1 - tau) t + tau p round differently: a few float32 ulps.
    for a, b in zip(fast, plain, strict=True):
        th.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    assert not all(th.equal(a, b) for a, b in zip(fast, plain, strict=True))


def test_subtask_sac_s_polyak_is_sb3_s_bit_for_bit():
    online, fast = target_pair()
    plain = [t.detach().clone() for t in fast]
    assert _fast.polyak_mul_add(online, fast, 0.005)
    polyak_update(online, plain, 0.005)
    assert_identical([t.detach() for t in fast], plain)


def test_paired_s_stacked_adam_is_the_same_per_tensor_arithmetic_bit_for_bit():
    def steps() -> list[th.Tensor]:
        th.manual_seed(0)
        params = [th.nn.Parameter(th.randn(3, 4, 5)), th.nn.Parameter(th.randn(3, 1, 5))]
        optimizer = StackedAdam(params, lr=1e-2)
        for active in ([True, False, True], [False, True, True], [True, True, True]):
            for param in params:
                param.grad = th.randn_like(param)
            optimizer.step(th.tensor(active))
        states = [optimizer.state[p][key] for p in params for key in ("step", "exp_avg", "exp_avg_sq")]
        return [p.detach() for p in params] + states

    fast, plain = on_both_paths(steps)
    assert_identical(fast, plain)


# ---------------------------------------------------------------------------------------- whole training runs


def rooms_rosac() -> ROSAC:
    options = dict(learning_starts=100, batch_size=16, seed=0, precision="fp32", policy_kwargs=dict(net_arch=[16, 16]))
    return ROSAC("MultiTaskPolicy", gym.make("RobustRooms-v0"), **options)


def trained(model, steps: int, without: str | None = None):
    """``model`` after ``steps`` env steps of ``learn``; with ``without``, torch's ``without`` is missing meanwhile."""
    with pytest.MonkeyPatch.context() as patch, warnings.catch_warnings():
        if without is not None:
            warnings.simplefilter("ignore", RuntimeWarning)  # the fallback's warning, tested below
            patch.delattr(th, without)
        model.learn(steps)
    return model


def test_rosac_trains_on_rooms_to_the_same_weights_on_both_paths():
    """Every trick but the Polyak lerp is exact: with SB3's average on both paths, the runs agree bit for bit."""
    fast, plain = on_both_paths(lambda: trained(rooms_rosac(), 300).policy.state_dict())
    # The lerp rounds apart from SB3's average by an ulp per update; 200 updates leave the weights
    # within 1e-5 of each other (longer runs amplify it: an adversary choice or completion flips).
    for key in plain:
        th.testing.assert_close(fast[key], plain[key], rtol=0, atol=1e-5)
    same_average, _ = on_both_paths(lambda: trained(rooms_rosac(), 300, without="_foreach_lerp_").policy.state_dict())
    assert state_equal(same_average, plain)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_rosac_trains_on_f110_bit_for_bit_on_both_paths_with_sb3_s_average(precision):
    """F1/10th's 1,081-wide observations take the wide first layer, and in bf16 the cached weight casts."""

    def run() -> dict[str, th.Tensor]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # bf16 is emulated (and warns) on CPUs without it
            model = ROSAC(
                "MultiTaskPolicy",
                gym.make("RobustF110-v0"),
                learning_starts=150,
                batch_size=16,
                seed=0,
                precision=precision,
                policy_kwargs=dict(net_arch=[32, 32]),
            )
        assert model.policy.precision == precision
        return trained(model, 250, without="_foreach_lerp_").policy.state_dict()

    fast, plain = on_both_paths(run)
    assert state_equal(fast, plain)


@pytest.mark.parametrize(("env_id", "precision"), [("RobustRooms-v0", "fp32"), ("RobustF110-v0", "bf16")])
def test_subtask_sac_trains_bit_for_bit_on_both_paths(env_id, precision):
    """The fast path's copy of SB3's SAC.train against SB3's own, called through super()."""

    def run() -> tuple[dict[str, th.Tensor], dict[str, float]]:
        mdp = SubtaskMDP(gym.make(env_id), 0, bonus="plain", start="naive")
        options = dict(learning_starts=100, batch_size=32, policy_kwargs=dict(net_arch=[16, 16]), seed=0, device="cpu")
        model = SubtaskSAC("MlpPolicy", mdp, precision=precision, **options)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.learn(300)
        logs = {k: v for k, v in model.logger.name_to_value.items() if k.startswith("train/")}
        return model.policy.state_dict(), logs

    (fast, fast_logs), (plain, plain_logs) = on_both_paths(run)
    assert state_equal(fast, plain)
    assert fast_logs and fast_logs == plain_logs


# ---------------------------------------------------------------------------------------- fallback


def test_adam_step_without_the_fused_kernel_takes_optimizer_step_warning_once(monkeypatch):
    params = [th.nn.Parameter(th.ones(3))]
    optimizer = th.optim.Adam(params, lr=0.1, fused=True)
    params[0].grad = th.ones(3)
    optimizer.step()  # state initialised: the kernel would apply
    calls = []
    monkeypatch.delattr(th, "_fused_adam_")
    # torch's own fused step needs the kernel too: count the calls instead of running it.
    monkeypatch.setattr(th.optim.Adam, "step", lambda self, closure=None: calls.append(self))
    with pytest.warns(RuntimeWarning, match="has no _fused_adam_; adam_step takes its plain path") as record:
        optim.adam_step(optimizer)
        optim.adam_step(optimizer)
    assert calls == [optimizer, optimizer] and len(record) == 1


def test_adam_step_without_the_optimiser_hook_registries_takes_optimizer_step(monkeypatch):
    params = [th.nn.Parameter(th.ones(3))]
    optimizer = th.optim.Adam(params, lr=0.1, fused=True)
    params[0].grad = th.ones(3)
    optimizer.step()
    monkeypatch.delattr(sys.modules["torch.optim.optimizer"], "_global_optimizer_pre_hooks")
    with pytest.warns(RuntimeWarning, match="_global_optimizer_pre_hooks"):
        assert not _fast.adam_step(optimizer)


def test_the_weight_cast_without_version_bumps_casts_at_every_forward_warning_once(monkeypatch):
    layer = stacked_layer(3, 5, th.bfloat16)
    monkeypatch.delattr(th.autograd.graph, "increment_version")
    with pytest.warns(RuntimeWarning, match="has no increment_version; weight_cast takes its plain path") as record:
        first = layer.compute_weight()
        with th.no_grad():
            layer.weight.data.add_(1.0)  # a write no counter sees: the plain cast follows it anyway
        second = layer.compute_weight()
        _fast.weights_written([layer.weight])
    assert len(record) == 1
    assert second.requires_grad and th.equal(second, layer.weight.detach().to(th.bfloat16))
    assert not th.equal(first, second)


def test_rosac_s_polyak_without_the_multi_tensor_lerp_is_sb3_s_average_warning_once(monkeypatch):
    model = small_rosac(tau=0.05)
    online, target = target_pair()
    expected = [t.detach().clone() for t in target]
    polyak_update(online, expected, 0.05)
    monkeypatch.delattr(th, "_foreach_lerp_")
    with pytest.warns(RuntimeWarning, match="has no _foreach_lerp_; polyak_lerp takes its plain path") as record:
        model._update_target(online, target)
        model._update_target(online, [t.detach().clone() for t in target])
    assert len(record) == 1
    assert_identical([t.detach() for t in target], expected)


@pytest.mark.parametrize("missing", ["_foreach_mul_", "_foreach_add_"])
def test_subtask_sac_s_polyak_without_multi_tensor_ops_falls_back(monkeypatch, missing):
    online, target = target_pair()
    monkeypatch.delattr(th, missing)
    with pytest.warns(RuntimeWarning, match=f"has no {missing}; polyak_mul_add takes its plain path"):
        assert not _fast.polyak_mul_add(online, target, 0.005)


def test_stacked_adam_without_multi_tensor_ops_takes_the_per_tensor_path(monkeypatch):
    th.manual_seed(0)
    params = [th.nn.Parameter(th.randn(3, 2, 2))]
    reference = [th.nn.Parameter(params[0].detach().clone())]
    grad = th.randn(3, 2, 2)
    for group in (params, reference):
        group[0].grad = grad.clone()
    with fast_path(False):
        StackedAdam(reference, lr=0.1).step(th.tensor([True, False, True]))
    monkeypatch.delattr(th, "_foreach_div")
    with pytest.warns(RuntimeWarning, match="has no _foreach_div; foreach takes its plain path"):
        StackedAdam(params, lr=0.1).step(th.tensor([True, False, True]))
    assert_identical([params[0].detach()], [reference[0].detach()])


# ---------------------------------------------------------------------------------------- one place


def test_no_module_but_the_fast_path_s_uses_torch_s_internals():
    """The issue's done-when: the version counter, the training flag's dict entry, multi-tensor and fused
    kernels, optimiser hook registries, module registries and hand-written autograd only in ``_fast.py``."""
    internals = re.compile(
        r"\._version\b|increment_version|__dict__\[.training.\]|_foreach_|_fused_adam_|_optimizer_step_\w*hooks"
        r"|_global_optimizer_|\._modules\b(?!\()|autograd\.Function|getclosurevars"
    )
    found = [
        f"{path.relative_to(SOURCE)}:{number}: {line.strip()}"
        for path in sorted(SOURCE.rglob("*.py"))
        if path.name != "_fast.py"
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if internals.search(line)
    ]
    assert found == []

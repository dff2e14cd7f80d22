"""The training loops' speed tricks, and with them every use of torch's or SB3's internals, behind one switch.

Each trick here does what a plain path of public torch and SB3 calls does, with fewer Python
calls; on Rooms' small networks per-call overhead, not arithmetic, is the cost of an update. The
plain path lives with the caller, which asks this module first: a function here returns ``None``
or ``False`` when the caller must take its plain path.

**The switch.** ``robust_options.algos.set_fast_path(False)`` sends every caller down its plain
path from then on, and ``fast_path_enabled()`` says which path is on. At import the environment
variable ``ROBUST_OPTIONS_FAST_PATH`` sets it (``0``/``false``/``no``/``off``: plain;
``1``/``true``/``yes``/``on`` or unset: fast, the default). :func:`set_fast_path` sets that
variable too, so that processes started afterwards (AROSAC's process backend, ``SubprocVecEnv``)
follow it; the workers of a Ray cluster read their own environment.

**Fallback.** Where the installed torch lacks an internal a trick needs, that trick takes the
plain path, with one ``RuntimeWarning`` per trick, instead of failing.

The tricks, each with its plain path and how their numbers compare:

* ``adam_step``: ``torch._fused_adam_`` called directly; plain ``optimizer.step()``; bit for bit.
* ``zero_grad``: ``param.grad = None`` for each parameter; plain
  ``optimizer.zero_grad(set_to_none=True)``; bit for bit.
* ``weight_cast``: the bfloat16 cast of a first layer's weight made once per ``weight._version``
  (bumped with ``increment_version`` after writes that leave it alone); plain: a cast at every
  forward; bit for bit.
* ``wide_linear``: a hand-written ``autograd.Function`` reading the shared observation block once;
  plain: ``bmm`` and ``baddbmm`` on the inputs repeated per critic; bit for bit.
* ``layers``: ``nn.Sequential._modules`` read, each layer's function called directly; plain:
  ``nn.Sequential``'s own call and ``net[0]``; bit for bit.
* ``training_flags``: ``module.__dict__["training"]`` written; plain ``module.train(mode)``; no
  numbers involved.
* ``polyak_lerp`` (ROSAC's targets): ``torch._foreach_lerp_``; plain SB3's ``polyak_update``; equal
  to rounding (a lerp and ``(1 - tau) target + tau params`` round differently).
* ``polyak_mul_add`` (SubtaskSAC's targets): ``torch._foreach_mul_`` and ``_foreach_add_``; plain
  SB3's ``polyak_update``; bit for bit.
* ``foreach`` (PAIRED's per-subtask Adam): ``torch._foreach_<op>``; plain ``torch.<op>`` per
  tensor; bit for bit.

Where a caller keeps a trick of its own that needs no internals (SubtaskSAC's update, the
policy's mode switch that repeats nothing), it reads :func:`fast_path_enabled` too.
``tests/test_fast_path.py`` compares the two paths trick by trick and end to end.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch as th
from torch import nn
from torch.optim import optimizer as torch_optimizer

from robust_options._validation import boolean

__all__ = [
    "ENVIRONMENT_VARIABLE",
    "adam_step",
    "cached_cast",
    "fast_path_enabled",
    "foreach",
    "layers",
    "optimizer_stepped",
    "polyak_lerp",
    "polyak_mul_add",
    "set_fast_path",
    "set_training_flags",
    "weights_written",
    "wide_linear",
    "zero_grad",
]

ENVIRONMENT_VARIABLE = "ROBUST_OPTIONS_FAST_PATH"
_ON, _OFF = ("1", "true", "yes", "on", ""), ("0", "false", "no", "off")


def _read_environment() -> bool:
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip().lower()
    if value not in _ON + _OFF:
        raise ValueError(
            f"{ENVIRONMENT_VARIABLE} must be one of 1, true, yes, on (the fast path) or 0, false, no, off "
            f"(the plain path), got {os.environ[ENVIRONMENT_VARIABLE]!r}"
        )
    return value in _ON


_enabled = _read_environment()
# Bumped by every switch: a weight cast made before it is never reused after it.
_epoch = 0
_warned: set[str] = set()


def fast_path_enabled() -> bool:
    """Whether the speed tricks are on (the default); see the module docstring."""
    return _enabled


def set_fast_path(enabled: bool) -> None:
    """Turn the speed tricks on (``True``, the default) or send every caller down its plain path (``False``).

    Also sets ``ROBUST_OPTIONS_FAST_PATH``, for the processes started from here on.
    """
    global _enabled, _epoch
    _enabled = boolean(enabled, "enabled")
    _epoch += 1
    os.environ[ENVIRONMENT_VARIABLE] = "1" if _enabled else "0"


def _internal(owner: Any, name: str, trick: str, plain: str) -> Any:
    """``owner.name``, or ``None`` (warning once per trick) where this torch has no such internal."""
    found = getattr(owner, name, None)
    if found is None:
        _missing(name, trick, plain)
    return found


def _missing(name: str, trick: str, plain: str) -> None:
    if trick not in _warned:
        _warned.add(trick)
        warnings.warn(
            f"robust_options: torch {th.__version__} has no {name}; {trick} takes its plain path ({plain})",
            RuntimeWarning,
            stacklevel=4,
        )


# ---------------------------------------------------------------------------------------- optimisers


def zero_grad(optimizer: th.optim.Optimizer) -> bool:
    """Every gradient of ``optimizer``'s parameters set to ``None``, without ``zero_grad``'s profiler scope and
    checks; ``False`` on the plain path."""
    if not _enabled:
        return False
    for group in optimizer.param_groups:
        for param in group["params"]:
            param.grad = None
    return True


def adam_step(optimizer: th.optim.Optimizer) -> bool:
    """A plain fused Adam's step straight through its kernel; ``False`` where ``optimizer.step()`` must run.

    The same kernel, arguments and state updates as ``torch.optim.Adam(fused=True).step()``, bit
    for bit, without the step's bookkeeping (a profiler scope, the hook and grad-mode wrappers,
    state initialisation, grouping tensors by device and dtype). The step post-hooks still run.
    Anything else is left to ``optimizer.step()``: another optimiser or a subclass, options the
    kernel call here does not pass (AMSGrad, ``maximize``, decoupled weight decay, tensor learning
    rates or betas, several parameter groups), step pre-hooks or global hooks, a replaced ``step``
    (a torch LR scheduler's), a parameter without gradient or state (the first step), mixed
    devices or dtypes.
    """
    if not _enabled or type(optimizer) is not th.optim.Adam or not optimizer.param_groups[0].get("fused"):
        return False
    plain = "optimizer.step()"
    kernel: Callable[..., None] | None = _internal(th, "_fused_adam_", "adam_step", plain)
    add: Callable[..., None] | None = _internal(th, "_foreach_add_", "adam_step", plain)
    post_hooks = _internal(optimizer, "_optimizer_step_post_hooks", "adam_step", plain)
    if kernel is None or add is None or post_hooks is None:
        return False
    plan = _fused_adam_arguments(optimizer)
    if plan is None:
        return False
    params, grads, exp_avgs, exp_avg_sqs, steps, options = plan
    with th.no_grad():
        add(steps, 1)
        kernel(params, grads, exp_avgs, exp_avg_sqs, [], steps, **options, grad_scale=None, found_inf=None)
    for hook in tuple(post_hooks.values()):
        hook(optimizer, (), {})
    return True


def _has_other_hooks(optimizer: th.optim.Optimizer) -> bool:
    """Whether step pre-hooks or global hooks are registered (or this torch keeps them where it cannot be asked)."""
    registries = [
        _internal(optimizer, "_optimizer_step_pre_hooks", "adam_step", "optimizer.step()"),
        _internal(torch_optimizer, "_global_optimizer_pre_hooks", "adam_step", "optimizer.step()"),
        _internal(torch_optimizer, "_global_optimizer_post_hooks", "adam_step", "optimizer.step()"),
    ]
    return any(registry is None or len(registry) for registry in registries)


def _fused_adam_arguments(optimizer: th.optim.Optimizer) -> tuple[Any, ...] | None:
    """The arguments of :func:`adam_step`'s kernel call for ``optimizer``, or ``None`` where it does not apply."""
    if type(optimizer) is not th.optim.Adam or "step" in optimizer.__dict__ or len(optimizer.param_groups) != 1:
        return None
    group = optimizer.param_groups[0]
    lr, (beta1, beta2) = group["lr"], group["betas"]
    if (
        not group.get("fused")
        or group["amsgrad"]
        or group["maximize"]
        or group["differentiable"]
        or group["capturable"]
        or group.get("decoupled_weight_decay", False)
        or not all(type(value) is float for value in (lr, beta1, beta2))
        or _has_other_hooks(optimizer)
    ):
        return None
    params = group["params"]
    first = params[0]
    state = optimizer.state
    grads, exp_avgs, exp_avg_sqs, steps = [], [], [], []
    for param in params:
        grad, param_state = param.grad, state.get(param)
        if grad is None or grad.is_sparse or not param_state:
            return None
        if param.dtype != first.dtype or param.device != first.device:
            return None
        grads.append(grad)
        exp_avgs.append(param_state["exp_avg"])
        exp_avg_sqs.append(param_state["exp_avg_sq"])
        steps.append(param_state["step"])
    options = dict(
        amsgrad=False,
        lr=lr,
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        maximize=False,
    )
    return params, grads, exp_avgs, exp_avg_sqs, steps, options


# ---------------------------------------------------------------------------------------- weight casts

_CAST_PLAIN = "the weight cast at every forward"


def _version_bump() -> Callable[[Sequence[th.Tensor]], None] | None:
    return _internal(th.autograd.graph, "increment_version", "weight_cast", _CAST_PLAIN)


def cached_cast(layer: nn.Module, weight: th.Tensor, dtype: th.dtype) -> th.Tensor | None:
    """``weight`` cast to ``dtype`` (no gradient), made once per version of ``weight``; ``None`` on the plain path.

    The cast is kept on ``layer``, keyed on the weight's version counter, which every in-place
    write bumps; writes that leave it alone are reported by :func:`optimizer_stepped` and
    :func:`weights_written`.
    """
    if not _enabled or _version_bump() is None:
        return None
    version = _internal(weight, "_version", "weight_cast", _CAST_PLAIN)
    if version is None:
        return None
    key = (version, dtype, _epoch)
    cast = layer.__dict__.get("_fast_weight_cast")
    if cast is None or cast[0] != key:
        with th.no_grad():
            cast = layer.__dict__["_fast_weight_cast"] = (key, weight.detach().to(dtype))
    return cast[1]


def weights_written(tensors: Sequence[th.Tensor]) -> None:
    """Mark ``tensors`` as changed for :func:`cached_cast` after a write that leaves their version counters alone.

    Such writes: fused Adam's kernel, and SB3's ``polyak_update`` (through ``.data``). Nothing to do on
    the plain path, which casts at every forward.
    """
    bump = _version_bump() if _enabled else None
    if bump is not None and tensors:
        bump(list(tensors))


def optimizer_stepped(optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
    """A step post-hook: :func:`weights_written` for every parameter ``optimizer`` has just stepped."""
    weights_written([param for group in optimizer.param_groups for param in group["params"]])


# ---------------------------------------------------------------------------------------- the wide first layer


class _WideLinear(th.autograd.Function):
    """``[x, a] W + b`` for ``R`` stacks of networks reading the same ``x``, without copying ``x`` R times.

    ``x (K, N, d)`` is shared by the ``R`` blocks of ``K`` stacks of ``weight (R * K, d + A, h)``
    (the critics: R = n_critics; the actor: R = 1, A = 0); ``a (K, N, A)`` is the action part.
    ``x W_s`` multiplies in the dtype of ``low`` (a cast of ``weight``: bfloat16 or the weight
    itself), everything else in float32. Backward writes the weight gradient into one fresh tensor
    (no zero-filled slice gradients) and computes only the gradients that are needed.
    """

    @staticmethod
    def forward(ctx, x, actions, weight, bias, low, repeats):
        k, n, d = x.shape
        x_low = x.to(low.dtype)
        out = th.empty(repeats * k, n, weight.shape[-1], dtype=weight.dtype, device=weight.device)
        for r in range(repeats):
            out[r * k : (r + 1) * k] = th.bmm(x_low, low[r * k : (r + 1) * k, :d])
        out += bias
        a_rep = None
        if actions is not None:
            a_rep = actions.unsqueeze(0).expand(repeats, *actions.shape).reshape(repeats * k, n, -1)
            out.baddbmm_(a_rep, weight[:, d:])
        ctx.save_for_backward(x_low, a_rep, weight)
        ctx.repeats, ctx.x_dtype = repeats, x.dtype
        return out

    @staticmethod
    def backward(ctx, grad):
        x_low, a_rep, weight = ctx.saved_tensors
        repeats, (k, n, d) = ctx.repeats, x_low.shape
        need_x, need_a, need_w, need_b = ctx.needs_input_grad[:4]
        grad_x = grad_a = grad_w = grad_b = None
        if need_w:
            grad_w = th.empty_like(weight)
            grad_low = grad.to(x_low.dtype)
            x_t = x_low.transpose(1, 2)
            for r in range(repeats):
                grad_w[r * k : (r + 1) * k, :d] = th.bmm(x_t, grad_low[r * k : (r + 1) * k])
            if a_rep is not None:
                grad_w[:, d:] = th.bmm(a_rep.transpose(1, 2), grad)
        if need_b:
            grad_b = grad.sum(dim=1, keepdim=True)
        if need_a:
            grad_a = th.bmm(grad, weight[:, d:].transpose(1, 2)).view(repeats, k, n, -1).sum(dim=0)
        if need_x:
            w_t = weight[:, :d].transpose(1, 2)
            grad_x = sum(th.bmm(grad[r * k : (r + 1) * k], w_t[r * k : (r + 1) * k]) for r in range(repeats))
            grad_x = grad_x.to(ctx.x_dtype)
        return grad_x, grad_a, grad_w, grad_b, None, None


def wide_linear(
    weight: th.Tensor, bias: th.Tensor, low: th.Tensor, x: th.Tensor, actions: th.Tensor | None, repeats: int
) -> th.Tensor | None:
    """:class:`_WideLinear` (``low``: the weight in the compute dtype); ``None`` on the plain path."""
    if not _enabled:
        return None
    return _WideLinear.apply(x, actions, weight, bias, low, repeats)


# ---------------------------------------------------------------------------------------- layers and modes


def layers(sequential: nn.Sequential) -> tuple[nn.Module, ...] | None:
    """The modules of ``sequential`` in order, read from its registry; ``None`` on the plain path.

    :class:`~robust_options.algos.common.networks.StackedMLP` then calls each layer's function
    itself, skipping per-module ``__call__`` (and so forward hooks).
    """
    if not _enabled:
        return None
    registry = _internal(sequential, "_modules", "layers", "nn.Sequential's own calls")
    return None if registry is None else tuple(registry.values())


def set_training_flags(modules: Sequence[nn.Module], mode: bool) -> bool:
    """Write ``training`` on each of ``modules`` past ``nn.Module.train``'s walk; ``False`` on the plain path.

    For modules none of which overrides ``train`` (the caller checks), this is all ``train`` does.
    """
    if not _enabled or not modules:
        return False
    if "training" not in modules[0].__dict__:
        _missing("nn.Module.__dict__['training']", "training_flags", "module.train(mode)")
        return False
    for module in modules:
        module.__dict__["training"] = mode
    return True


# ---------------------------------------------------------------------------------------- averages and Adam


def polyak_lerp(params: Sequence[th.Tensor], target_params: Sequence[th.Tensor], tau: float) -> bool:
    """``target <- target + tau (params - target)``, one multi-tensor lerp; ``False`` on the plain path.

    In place on the tensors themselves, so the version counters move (:func:`cached_cast`). It
    rounds as ``torch.lerp``, not as SB3's ``(1 - tau) target + tau params``.
    """
    lerp = _internal(th, "_foreach_lerp_", "polyak_lerp", "SB3's polyak_update") if _enabled else None
    if lerp is None:
        return False
    with th.no_grad():
        lerp(list(target_params), list(params), tau)
    return True


def polyak_mul_add(params: Sequence[th.Tensor], target_params: Sequence[th.Tensor], tau: float) -> bool:
    """SB3's ``polyak_update`` as two multi-tensor operations, bit for bit; ``False`` on the plain path."""
    if not _enabled:
        return False
    mul = _internal(th, "_foreach_mul_", "polyak_mul_add", "SB3's polyak_update")
    add = _internal(th, "_foreach_add_", "polyak_mul_add", "SB3's polyak_update")
    if mul is None or add is None:
        return False
    with th.no_grad():
        mul(list(target_params), 1.0 - tau)
        add(list(target_params), list(params), alpha=tau)
    return True


def foreach(name: str, *args: Any) -> list[th.Tensor] | None:
    """``torch._foreach_<name>(*args)`` over lists of tensors (an in-place ``name`` returns its first list); ``None``
    on the plain path, which applies ``torch.<name>`` (or ``Tensor.<name>``) per tensor."""
    function = _internal(th, f"_foreach_{name}", "foreach", f"torch.{name} per tensor") if _enabled else None
    if function is None:
        return None
    result = function(*args)
    return args[0] if name.endswith("_") else list(result)

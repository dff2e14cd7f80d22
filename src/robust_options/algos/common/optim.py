"""The optimiser calls of the training loops: ``zero_grad`` and Adam's step without their bookkeeping."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th
from torch.optim import optimizer as torch_optimizer

__all__ = ["adam_step", "clear_gradients"]


def clear_gradients(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.zero_grad()`` (``set_to_none=True``) without its profiler scope and checks.

    The same effect, every gradient of the optimiser's parameters set to ``None``; on Rooms'
    small networks ``zero_grad``'s bookkeeping costs more than the step it prepares.
    """
    for group in optimizer.param_groups:
        for param in group["params"]:
            param.grad = None


def adam_step(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.step()``; a plain fused Adam goes straight to its kernel.

    The same kernel, arguments and state updates as ``torch.optim.Adam(fused=True).step()``, bit for
    bit (``tests/test_throughput.py``), without the step's bookkeeping around it (a profiler scope,
    the hook and grad-mode wrappers, state initialisation, grouping the tensors by device and
    dtype): on Rooms' small networks that bookkeeping cost about as much as the kernel, about a
    twentieth of an update for ROSAC's two steps. The optimiser's step post-hooks still run.
    Anything else takes ``optimizer.step()``: another optimiser or a subclass, options the kernel
    call here does not pass (AMSGrad, ``maximize``, decoupled weight decay, tensor learning rates
    or betas, several parameter groups), step pre-hooks or global hooks, a replaced ``step``
    (a torch LR scheduler's), a parameter without gradient or state (the first step), mixed
    devices or dtypes.
    """
    kernel: Callable[..., None] | None = getattr(th, "_fused_adam_", None)
    plan = _fused_adam_arguments(optimizer) if kernel is not None else None
    if kernel is None or plan is None:
        optimizer.step()
        return
    params, grads, exp_avgs, exp_avg_sqs, steps, options = plan
    with th.no_grad():
        th._foreach_add_(steps, 1)
        kernel(params, grads, exp_avgs, exp_avg_sqs, [], steps, **options, grad_scale=None, found_inf=None)
    for hook in tuple(optimizer._optimizer_step_post_hooks.values()):
        hook(optimizer, (), {})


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
        or optimizer._optimizer_step_pre_hooks
        or torch_optimizer._global_optimizer_pre_hooks
        or torch_optimizer._global_optimizer_post_hooks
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

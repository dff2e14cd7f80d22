"""Stacked networks: the layers of K subtasks' networks evaluated as one batched matmul.

Shared by ROSAC's and AROSAC's :class:`~robust_options.algos.rosac.policies.MultiTaskPolicy` and
PAIRED's per-subtask actor-critics. The weights are stacked along a leading axis: inputs
``(K, N, d)``, row block ``k`` evaluated by subtask ``k``'s layer.
"""

from __future__ import annotations

import math
from typing import Any

import torch as th
from torch import nn
from torch.autograd.graph import increment_version

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "StackedLinear",
    "StackedMLP",
    "gaussian_sample",
    "mark_parameters_changed",
    "standard_normal",
    "wide_linear",
]

# The range of the actors' log standard deviations, as SB3's SAC.
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class StackedLinear(nn.Module):
    """``S`` independent linear layers applied to ``(S, N, in)`` inputs in one batched matmul.

    Initialised like ``torch.nn.Linear`` (uniform in ``+-1/sqrt(in)``), each stack on its own.
    """

    def __init__(self, stacks: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.stacks, self.in_features, self.out_features = stacks, in_features, out_features
        bound = 1.0 / math.sqrt(in_features) if in_features > 0 else 0.0
        self.weight = nn.Parameter(th.empty(stacks, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(stacks, 1, out_features).uniform_(-bound, bound))

    compute_dtype: th.dtype | None = None  # set on first layers while training in bfloat16
    _cast: tuple[int, th.dtype, th.Tensor] | None = None

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(S, N, in) -> (S, N, out)``."""
        if self.compute_dtype is None:
            if self.out_features == 1:
                return self._column(x)
            return th.baddbmm(self.bias, x, self.weight)
        return wide_linear(self, x)

    def _column(self, x: th.Tensor) -> th.Tensor:
        """One output feature (the critics' last layer) as a product and a sum, not a batched matmul.

        Torch's CPU ``baddbmm`` with one output column takes a slow path: on Rooms' ``(6, 100, 64)``
        critic outputs it took 2.5 times as long as the multiply-and-sum of the same arithmetic
        forward, 1.3 times with backward (``docs/rosac.md``, "Acting and the optimiser step").
        """
        return (x * self.weight.transpose(1, 2)).sum(dim=-1, keepdim=True) + self.bias

    def compute_weight(self) -> th.Tensor:
        """The weight in the compute dtype, cast once per weight version (an update bumps it)."""
        dtype = self.compute_dtype
        if dtype is None or dtype == self.weight.dtype:
            return self.weight
        version = self.weight._version
        if self._cast is None or self._cast[0] != version or self._cast[1] != dtype:
            with th.no_grad():
                self._cast = (version, dtype, self.weight.detach().to(dtype))
        return self._cast[2]

    def extra_repr(self) -> str:
        return f"stacks={self.stacks}, in_features={self.in_features}, out_features={self.out_features}"


def mark_parameters_changed(optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
    """Bump the version counter of every parameter ``optimizer`` has just stepped.

    Fused Adam writes the parameters in one kernel that leaves their version counters alone, and
    :meth:`StackedLinear.compute_weight` reads the counter to know when its bfloat16 copy is stale:
    without this, bf16 training multiplied by the initial first-layer weights forever.
    """
    increment_version([p for group in optimizer.param_groups for p in group["params"]])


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


def wide_linear(layer: StackedLinear, x: th.Tensor, actions: th.Tensor | None = None, repeats: int = 1) -> th.Tensor:
    """``layer`` on ``[x, actions]`` for ``repeats`` blocks of stacks sharing ``x`` (see :class:`_WideLinear`)."""
    return _WideLinear.apply(x, actions, layer.weight, layer.bias, layer.compute_weight(), repeats)


class StackedMLP(nn.Module):
    """``S`` independent MLPs (same shape) evaluated together on ``(S, N, in)`` inputs.

    With ``layer_norm``, each hidden layer's output is normalised over its features (a
    parameter-free ``LayerNorm``: no per-stack scale or shift) before the activation. That bounds
    every hidden feature, so a critic's output can only grow through its last layer's weights.
    """

    def __init__(
        self,
        stacks: int,
        in_features: int,
        hidden: list[int],
        out_features: int | None,
        activation_fn: type[nn.Module],
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_features
        for size in hidden:
            layers.append(StackedLinear(stacks, width, size))
            if layer_norm:
                layers.append(nn.LayerNorm(size, elementwise_affine=False))
            layers.append(activation_fn())
            width = size
        if out_features is not None:
            layers.append(StackedLinear(stacks, width, out_features))
            width = out_features
        self.net = nn.Sequential(*layers)
        self.out_features = width

    def first_layer(self) -> nn.Module | None:
        """The layer that reads the input (``None`` for an empty MLP)."""
        return next(iter(self.net._modules.values()), None)

    def forward(self, x: th.Tensor, start: int = 0) -> th.Tensor:
        """``(S, N, in) -> (S, N, out)``, from layer ``start`` on (the critics apply their first layer themselves).

        The layers are run one after another here, not through ``nn.Sequential`` and each module's
        ``__call__``: on Rooms' small networks the per-call overhead, not the arithmetic, is the
        cost of an update. Forward hooks on the layers are therefore not run.
        """
        for layer in tuple(self.net._modules.values())[start:]:
            if isinstance(layer, StackedLinear):
                x = layer.forward(x)
            elif type(layer) is nn.ReLU and not layer.inplace:
                x = th.relu(x)
            elif type(layer) is nn.Tanh:
                x = th.tanh(x)
            elif type(layer) is nn.LayerNorm and layer.weight is None:
                x = nn.functional.layer_norm(x, layer.normalized_shape, eps=layer.eps)
            else:
                x = layer(x)
        return x


def standard_normal(shape: th.Size | tuple[int, ...], like: th.Tensor, generator: th.Generator | None) -> th.Tensor:
    """Standard normal noise of ``shape`` with ``like``'s dtype and device, drawn from ``generator``.

    The noise is drawn on the generator's own device and then moved, so a CPU generator serves a
    policy on any device (torch refuses a CPU generator for a CUDA tensor) and a seed gives the same
    numbers on every device. Without a generator, torch's default one for ``like``'s device is used.
    """
    if generator is None:
        return th.randn(shape, dtype=like.dtype, device=like.device)
    noise = th.randn(shape, generator=generator, dtype=like.dtype, device=generator.device)
    return noise.to(like.device)


def gaussian_sample(
    mean: th.Tensor, log_std: th.Tensor, generator: th.Generator | None = None
) -> tuple[th.Tensor, th.Tensor]:
    """The standard noise and the reparametrised pre-squash sample ``mean + std * noise``."""
    noise = standard_normal(mean.shape, mean, generator)
    return noise, mean + log_std.exp() * noise

"""Stacked networks: the layers of K subtasks' networks evaluated as one batched matmul.

Shared by ROSAC's and AROSAC's :class:`~robust_options.algos.rosac.policies.MultiTaskPolicy` and
PAIRED's per-subtask actor-critics. The weights are stacked along a leading axis: inputs
``(K, N, d)``, row block ``k`` evaluated by subtask ``k``'s layer.
"""

from __future__ import annotations

import math

import torch as th
from torch import nn

from robust_options.algos.common import _fast

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "StackedLinear",
    "StackedMLP",
    "gaussian_sample",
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

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(S, N, in) -> (S, N, out)``."""
        if self.compute_dtype is None:
            if self.out_features == 1:
                return self._column(x)
            return th.baddbmm(self.bias, x, self.weight)
        return wide_linear(self, x)

    def _column(self, x: th.Tensor) -> th.Tensor:
        """One output feature (the critics' last layer) as a product and a sum, not a batched matmul.

        Torch's CPU ``baddbmm`` with one output column takes a slow path (``docs/rosac.md``,
        "Acting and the optimiser step", has the measurements).
        """
        return (x * self.weight.transpose(1, 2)).sum(dim=-1, keepdim=True) + self.bias

    def compute_weight(self) -> th.Tensor:
        """The weight in the compute dtype: a cast (differentiable on the plain path; kept per version on the fast)."""
        dtype = self.compute_dtype
        if dtype is None or dtype == self.weight.dtype:
            return self.weight
        cast = _fast.cached_cast(self, self.weight, dtype)
        return self.weight.to(dtype) if cast is None else cast

    def extra_repr(self) -> str:
        return f"stacks={self.stacks}, in_features={self.in_features}, out_features={self.out_features}"


def wide_linear(layer: StackedLinear, x: th.Tensor, actions: th.Tensor | None = None, repeats: int = 1) -> th.Tensor:
    """``layer`` on ``[x, actions]`` for ``repeats`` blocks of stacks sharing ``x``, ``(repeats * K, N, out)``.

    ``x (K, N, d)`` is read by the ``repeats`` blocks of ``K`` stacks of ``layer`` (the critics:
    ``repeats = n_critics``; the actor: 1, without actions); ``actions (K, N, A)`` is the rest of
    each row. ``x W_s`` multiplies in ``layer.compute_dtype`` (where set), the action part and the
    bias in float32. The fast path does it without the ``repeats``-fold copy of ``x``
    (:mod:`~robust_options.algos.common._fast`).
    """
    low = layer.compute_weight()
    fast = _fast.wide_linear(layer.weight, layer.bias, low, x, actions, repeats)
    if fast is not None:
        return fast
    k, n, d = x.shape
    x_rep = x.unsqueeze(0).expand(repeats, k, n, d).reshape(repeats * k, n, d)
    out = th.bmm(x_rep.to(low.dtype), low[:, :d]).to(layer.weight.dtype) + layer.bias
    if actions is None:
        return out
    a_rep = actions.unsqueeze(0).expand(repeats, *actions.shape).reshape(repeats * k, n, -1)
    return th.baddbmm(out, a_rep, layer.weight[:, d:])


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
        found = _fast.layers(self.net)
        if found is None:
            return self.net[0] if len(self.net) else None
        return found[0] if found else None

    def forward(self, x: th.Tensor, start: int = 0) -> th.Tensor:
        """``(S, N, in) -> (S, N, out)``, from layer ``start`` on (the critics apply their first layer themselves).

        On the fast path the layers' functions are called one after another here, not through
        ``nn.Sequential`` and each module's ``__call__`` (so forward hooks on the layers are not run).
        """
        found = _fast.layers(self.net)
        if found is None:
            return (self.net[start:] if start else self.net)(x)
        for layer in found[start:]:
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

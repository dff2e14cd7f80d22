"""The optimiser calls of the training loops: ``zero_grad`` and Adam's step, through the fast path where it is on."""

from __future__ import annotations

import torch as th

from robust_options.algos.common import _fast

__all__ = ["adam_step", "clear_gradients"]


def clear_gradients(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.zero_grad(set_to_none=True)``: every gradient of the optimiser's parameters set to ``None``.

    The fast path (:mod:`~robust_options.algos.common._fast`) sets them itself, without
    ``zero_grad``'s profiler scope and checks.
    """
    if not _fast.zero_grad(optimizer):
        optimizer.zero_grad(set_to_none=True)


def adam_step(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.step()``; on the fast path a plain fused Adam goes straight to its kernel, bit for bit."""
    if not _fast.adam_step(optimizer):
        optimizer.step()

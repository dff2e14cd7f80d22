"""What the machine offers a training process: its CPUs, and whether bfloat16 matrix products are fast."""

from __future__ import annotations

import os
from typing import Any

import torch as th

__all__ = ["PRECISIONS", "check_precision", "default_threads", "fast_bf16_available", "resolve_precision"]

# Matmul precision of the first layers while training: float32, or bfloat16 with float32 weights.
PRECISIONS: dict[str, th.dtype] = {"fp32": th.float32, "bf16": th.bfloat16}


def default_threads() -> int:
    """The number of CPUs this process may use: its CPU affinity, capped by a cgroup CPU quota and
    by ``OMP_NUM_THREADS`` where that is set to a positive number.

    torch's own default is the machine's physical cores, which oversubscribes a container limited
    to fewer (``docker --cpus``, Kubernetes limits) and ignores ``taskset``. Give this to
    ``torch.set_num_threads`` for one training process that should use every core it has; a user
    who set ``OMP_NUM_THREADS`` (as torch, numpy and MKL read it) keeps that limit.
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    try:
        with open("/sys/fs/cgroup/cpu.max") as file:  # cgroup v2: "<quota> <period>" or "max <period>"
            quota, period = file.read().split()[:2]
        if quota != "max":
            cpus = min(cpus, max(1, int(int(quota) // int(period))))
    except (OSError, ValueError):
        pass
    requested = os.environ.get("OMP_NUM_THREADS", "").strip()
    if requested.isdigit() and int(requested) > 0:
        cpus = min(cpus, int(requested))
    return max(1, cpus)


def fast_bf16_available(device: th.device | str = "cpu") -> bool:
    """Whether ``device`` multiplies bfloat16 matrices natively (CUDA with bf16, or a CPU with AVX512-BF16/AMX).

    On a CPU without those instructions, oneDNN emulates bfloat16 and it is slower than float32,
    so ``precision="auto"`` stays float32 there. CPU flags are read from ``/proc/cpuinfo`` (Linux);
    elsewhere this answers False.
    """
    device = th.device(device)
    if device.type == "cuda":
        return bool(th.cuda.is_available() and th.cuda.is_bf16_supported())
    if device.type != "cpu" or not th.backends.mkldnn.is_available():
        return False
    try:
        with open("/proc/cpuinfo") as file:
            flags = next((line.split(":", 1)[1].split() for line in file if line.startswith("flags")), [])
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def check_precision(precision: Any, name: str = "precision", *, resolved: bool = False) -> str:
    """``precision`` if it is ``"auto"``, ``"fp32"`` or ``"bf16"`` (``resolved``: not ``"auto"``), else ValueError."""
    allowed = tuple(PRECISIONS) if resolved else ("auto", *PRECISIONS)
    if precision not in allowed:
        hint = " (resolve 'auto' first: resolve_precision)" if resolved and precision == "auto" else ""
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}, got {precision!r}{hint}")
    return str(precision)


def resolve_precision(precision: str, device: th.device | str, features_dim: int) -> str:
    """``"fp32"`` or ``"bf16"`` for a requested ``precision`` (``"auto"``, ``"fp32"``, ``"bf16"``).

    ``"auto"`` takes bfloat16 where it is fast (:func:`fast_bf16_available`) and the observation is
    wide enough for the first layers to dominate the update (at least 256 features, as F1/10th's
    1,081 LiDAR ranges; on Rooms' 2 features the casts would cost more than they save). An explicit
    ``"bf16"`` where it is not fast still works, slowly, with a warning.
    """
    if check_precision(precision) == "auto":
        return "bf16" if features_dim >= 256 and fast_bf16_available(device) else "fp32"
    if precision == "bf16" and not fast_bf16_available(device):
        import warnings

        warnings.warn(
            f"precision='bf16': {device} has no fast bfloat16 matmul; it will be emulated (slower than fp32)",
            stacklevel=3,
        )
    return precision

"""What a benchmark's results record about the machine that measured them, in one place."""

from __future__ import annotations

import os
import platform
from typing import Any

import torch as th

from robust_options.algos.common.device import fast_bf16_available


def machine(**extra: Any) -> dict[str, Any]:
    """Processor, CPU count and whether the CPU multiplies bfloat16 natively, with ``extra`` entries."""
    return {
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "fast_bf16": fast_bf16_available("cpu"),
        "torch": th.__version__,
        **extra,
    }

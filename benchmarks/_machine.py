"""What a benchmark's results record about the machine that measured them, in one place."""

from __future__ import annotations

import os
import platform
from typing import Any

import torch as th

from robust_options.algos.common.device import fast_bf16_available


def cpu_model() -> str:
    """The CPU's model name as the OS reports it (Linux: ``/proc/cpuinfo``), else the processor's."""
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(**extra: Any) -> dict[str, Any]:
    """Processor, CPU model and count, and whether the CPU multiplies bfloat16 natively, with ``extra`` entries."""
    return {
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpus": os.cpu_count(),
        "fast_bf16": fast_bf16_available("cpu"),
        "torch": th.__version__,
        **extra,
    }

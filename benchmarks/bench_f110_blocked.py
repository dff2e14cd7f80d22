"""Throughput of RobustF110Blocked-v0: raw env steps per second on one CPU core, beside RobustF110Rooms-v0.

Random actions (the car crashes into a block or a wall every ~20 steps), and a lane-following
controller at full throttle, recorded and replayed (a completion every ~30 steps, each scanning the
completion observation and the one candidate); ``RobustF110Rooms-v0`` with the same random actions
in the same, interleaved runs (``_f110_throughput.py``).

    OMP_NUM_THREADS=1 python benchmarks/bench_f110_blocked.py

writes ``benchmarks/results/suite/f110_blocked/throughput.{json,md}``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from robust_options.envs.f110 import F110BlockedEnv

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _f110_throughput import main  # noqa: E402


def lane_action(state: np.ndarray, subtask: int) -> np.ndarray:
    """Pure pursuit, at full throttle, of a point 2.5 m up the lane's centre line (x = 1.25)."""
    x, _, _, heading = (float(v) for v in state[:4])
    error = (math.atan2(2.5, 1.25 - x) - heading + math.pi) % (2 * math.pi) - math.pi
    return np.array([1.0, np.clip(2.5 * error, -1.0, 1.0)], dtype=np.float32)


if __name__ == "__main__":
    main(
        "RobustF110Blocked-v0",
        lambda num_beams: F110BlockedEnv(num_beams=num_beams),
        lane_action,
        "benchmarks/bench_f110_blocked.py",
        HERE / "results" / "suite" / "f110_blocked" / "throughput",
        None,
    )

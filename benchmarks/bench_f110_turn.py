"""Throughput of RobustF110Turn-v0: raw env steps per second on one CPU core, beside RobustF110Rooms-v0.

Random steering (the car crashes every ~14 steps), and a follow-the-gap LiDAR controller,
recorded and replayed (a completion every ~29 steps, each scanning the completion observation and the
five candidates); ``RobustF110Rooms-v0`` with random actions in the same, interleaved runs
(``_f110_throughput.py``).

    OMP_NUM_THREADS=1 python benchmarks/bench_f110_turn.py

writes ``benchmarks/results/suite/f110_turn/throughput.{json,md}``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from robust_options.envs.f110 import F110TurnEnv

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _f110_throughput import main  # noqa: E402


def gap_action(env: F110TurnEnv):
    """The follow-the-gap controller of ``tests/test_f110_env.py``, reading the env's noise-free scan."""
    angles = env.beam_angles
    n = len(angles)

    def act(state: np.ndarray, subtask: int) -> np.ndarray:
        ranges = env.scan(state, subtask).astype(np.float64)
        smoothed = np.convolve(ranges, np.ones(31) / 31, mode="same")
        right, left = ranges[int(n * 25 / 230)], ranges[int(n * 205 / 230)]  # beams at -90 and +90 deg
        return np.array([np.clip(2.0 * angles[np.argmax(smoothed)] + 0.5 * (left - right), -1.0, 1.0)], np.float32)

    return act


if __name__ == "__main__":
    main(
        "RobustF110Turn-v0",
        lambda num_beams: F110TurnEnv(num_beams=num_beams),
        gap_action(F110TurnEnv()),
        "benchmarks/bench_f110_turn.py",
        HERE / "results" / "suite" / "f110_turn" / "throughput",
        None,
    )

"""Throughput of RobustF110ObstacleTesting-v0: raw env steps per second on one CPU core, beside RobustF110Rooms-v0.

Random actions (the car crashes every ~10 steps), and a centre-line-following controller at
u = 16, recorded and replayed (a completion every ~60 steps, each scanning the completion
observation and the six candidates); ``RobustF110Rooms-v0`` with the same random actions in the
same, interleaved runs (``_f110_throughput.py``).

    OMP_NUM_THREADS=1 python benchmarks/bench_f110_obstacle_testing.py

writes ``benchmarks/results/suite/f110_obstacle_testing/throughput.{json,md}``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from robust_options.envs.f110 import TESTING_MODES, F110ObstacleTestingEnv

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _f110_throughput import main  # noqa: E402

OBSTACLE = 5
LOOKAHEAD = (1.0, 1.0, 1.0, 2.2, 2.2, 1.0)  # metres; the sharp turns must start turning early


def centre_action(state: np.ndarray, subtask: int) -> np.ndarray:
    """Pure pursuit at u = 16 along the hall's middle (round the obstacle on its wider side)."""
    x, y, _, heading, ox, oy, _ = (float(v) for v in state)
    x0, y0, x1, y1 = TESTING_MODES[subtask].centre_line
    if subtask == OBSTACLE:
        passing = float(np.clip((ox - 2.0) / 2 if ox > 0 else (ox + 2.0) / 2, -0.95, 0.95))
        path = np.array(
            [(0, -12), (0, -4.6), (passing, oy - 0.9), (passing, oy + 0.9), (0, max(oy + 2.6, 4.6)), (0, 20)]
        )
    else:
        path = np.array([(0.0, -12.0), (x1, y1)] if subtask == 0 else [(0.0, -12.0), (x0, y0), (x1, y1)])
    lengths = np.hypot(*np.diff(path, axis=0).T)
    nearest = (math.inf, 0, 0.0)
    for i, (a, b, length) in enumerate(zip(path[:-1], path[1:], lengths)):
        t = float(np.clip(np.dot((x, y) - a, b - a) / length**2, 0.0, 1.0))
        distance = float(np.hypot(*((x, y) - (a + t * (b - a)))))
        if distance < nearest[0]:
            nearest = (distance, i, t * length)
    _, i, along = nearest
    along += LOOKAHEAD[subtask]
    while i < len(lengths) - 1 and along > lengths[i]:
        along -= lengths[i]
        i += 1
    tx, ty = path[i] + (path[i + 1] - path[i]) * along / lengths[i]
    error = (math.atan2(ty - y, tx - x) - heading + math.pi) % (2 * math.pi) - math.pi
    return np.array([16.0 / 25.0 - 1.0, np.clip(2.0 * error, -1.0, 1.0)], dtype=np.float32)


if __name__ == "__main__":
    main(
        "RobustF110ObstacleTesting-v0",
        lambda num_beams: F110ObstacleTestingEnv(num_beams=num_beams),
        centre_action,
        "benchmarks/bench_f110_obstacle_testing.py",
        HERE / "results" / "suite" / "f110_obstacle_testing" / "throughput",
        None,
    )

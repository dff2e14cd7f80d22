"""The LiDAR: exact ray-segment intersection over a fan of beams, compiled with numba.

Beams are spread evenly over -115 deg .. +115 deg about the heading (beam 0 at -115 deg, the car's
right; the last at +115 deg, its left); the reference scanner has 1081. A beam's range is the distance
to the nearest wall segment it hits, capped at 5 m. A single beam (``num_beams=1``) looks straight
ahead.

Per scan, each wall segment ``a -> b`` contributes ``t = ((a - p) x e) / (d x e)`` along the beam
direction ``d`` with ``e = b - a``: the numerator is shared by every beam, so the inner loop over beams
is a few multiply-adds, one division and the hit tests.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from robust_options._validation import positive_int

__all__ = ["FIELD_OF_VIEW", "LIDAR_RANGE", "NUM_BEAMS", "beam_angles", "scan", "scan_into"]

LIDAR_RANGE = 5.0
FIELD_OF_VIEW = math.radians(115.0)
"""Half the angular span of the fan: beams run from ``-FIELD_OF_VIEW`` to ``+FIELD_OF_VIEW``."""
NUM_BEAMS = 1081


def beam_angles(num_beams: int = NUM_BEAMS) -> np.ndarray:
    """Beam angles relative to the heading (radians), ascending from the car's right to its left."""
    num_beams = positive_int(num_beams, "num_beams")
    if num_beams == 1:
        return np.zeros(1)
    return np.linspace(-FIELD_OF_VIEW, FIELD_OF_VIEW, int(num_beams))


@numba.njit(cache=True, error_model="numpy")
def scan_into(x, y, heading, cos_angles, sin_angles, walls, max_range, out):  # pragma: no cover - compiled
    """Fill ``out`` (float32) with the ranges seen from ``(x, y, heading)``.

    ``cos_angles``/``sin_angles`` hold the beam angles relative to the heading; ``walls`` is ``(M, 4)``
    of segments ``(x0, y0, x1, y1)``. Ranges beyond ``max_range`` read ``max_range``.
    """
    n = cos_angles.shape[0]
    ch = math.cos(heading)
    sh = math.sin(heading)
    dx = np.empty(n)
    dy = np.empty(n)
    ranges = np.empty(n)
    for i in range(n):
        dx[i] = ch * cos_angles[i] - sh * sin_angles[i]
        dy[i] = sh * cos_angles[i] + ch * sin_angles[i]
        ranges[i] = max_range
    for k in range(walls.shape[0]):
        wx = walls[k, 0] - x
        wy = walls[k, 1] - y
        ex = walls[k, 2] - walls[k, 0]
        ey = walls[k, 3] - walls[k, 1]
        along_beam = wx * ey - wy * ex  # (a - p) x e = t (d x e)
        for i in range(n):
            # Branch-free so the loop vectorises: a beam parallel to the wall (d x e = 0) gives t or
            # s infinite or NaN, which fails the tests below (no fastmath: NaN must stay NaN).
            inverse = 1.0 / (dx[i] * ey - dy[i] * ex)
            t = along_beam * inverse
            s = (wx * dy[i] - wy * dx[i]) * inverse  # (a - p) x d = s (d x e)
            hit = (t > 0.0) & (s >= 0.0) & (s <= 1.0) & (t < ranges[i])
            ranges[i] = t if hit else ranges[i]
    for i in range(n):
        out[i] = ranges[i]


def scan(
    x: float,
    y: float,
    heading: float,
    walls: np.ndarray,
    num_beams: int = NUM_BEAMS,
    max_range: float = LIDAR_RANGE,
) -> np.ndarray:
    """The LiDAR ranges (float32, metres) seen from ``(x, y)`` with ``heading`` among ``walls`` ``(M, 4)``."""
    angles = beam_angles(num_beams)
    segments = np.ascontiguousarray(walls, dtype=np.float64)
    if segments.ndim != 2 or segments.shape[1] != 4:
        raise ValueError(f"walls must have shape (M, 4), got {segments.shape}")
    out = np.empty(len(angles), dtype=np.float32)
    scan_into(float(x), float(y), float(heading), np.cos(angles), np.sin(angles), segments, float(max_range), out)
    return out

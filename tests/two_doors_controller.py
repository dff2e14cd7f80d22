"""A scripted controller for RobustTwoDoorRooms-v0 used by the tests.

To the room's centre line, then out through the exit; ``up`` through the top door at ``up_x``
(2: the right door, which continues into the next room; -2: the left one, the trap). The waypoints
lie off the integer grid, so no step ends on a completion boundary (float32 observations round there).
"""

from __future__ import annotations

import math

import numpy as np

LEFT, RIGHT, UP = 0, 1, 2


def action_towards(x: float, y: float, target_x: float, target_y: float) -> tuple[float, float]:
    """Move straight towards the target by at most 1 (backwards for westward moves: headings span +-pi/2)."""
    dx, dy = target_x - x, target_y - y
    speed = min(1.0, math.hypot(dx, dy))
    if dx < 0:
        return -speed, math.atan2(-dy, -dx) / (math.pi / 2)
    return speed, math.atan2(dy, dx) / (math.pi / 2)


class DoorPolicy:
    """The controller, with SB3's ``predict`` on batches of Dict observations (and ``act`` on one)."""

    def __init__(self, up_x: float = 2.0) -> None:
        self.waypoints = {
            LEFT: [(0.25, 0.3), (-5.5, 0.3)],
            RIGHT: [(0.25, 0.3), (5.5, 0.3)],
            UP: [(up_x, 0.3), (up_x, 5.5)],
        }

    def predict(self, observation, deterministic: bool = True):
        """SB3's signature, on a batch of Dict observations."""
        positions = np.asarray(observation["observation"], dtype=np.float64).reshape(-1, 2) * 6.0
        actions = []
        for (x, y), subtask in zip(positions, np.asarray(observation["subtask"]).reshape(-1)):
            first, last = self.waypoints[int(subtask)]
            actions.append(action_towards(x, y, *(first if y < first[1] - 1e-3 else last)))
        return np.array(actions), None

    def act(self, observation) -> np.ndarray:
        """The action for one Dict observation (the env checker's policy)."""
        return self.predict(observation)[0][0]

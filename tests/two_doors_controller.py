"""A scripted controller for RobustTwoDoorRooms-v0 used by the tests.

To the room's centre line, then out through the exit; ``up`` through the top door at ``up_x``
(2: the right door, which continues into the next room; -2: the left one, the trap). The waypoints
lie off the integer grid, so no step ends on a completion boundary (float32 observations round there).
"""

from __future__ import annotations

import numpy as np

from rooms_controller import action_towards  # the same robot: the move towards a waypoint

LEFT, RIGHT, UP = 0, 1, 2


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
            actions.append(action_towards(np.array([x, y]), first if y < first[1] - 1e-3 else last))
        return np.array(actions), None

    def act(self, observation) -> np.ndarray:
        """The action for one Dict observation (the env checker's policy)."""
        return self.predict(observation)[0][0]

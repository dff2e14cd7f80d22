"""The F1/10th diagnosis script (benchmarks/investigations/diagnose_f110.py) counts and locates what really happened."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import robust_options  # noqa: F401
from robust_options.algos import ROSAC
from robust_options.envs.f110.dynamics import CRASH_DISTANCE, wall_distance
from robust_options.envs.f110.lidar import beam_angles
from robust_options.envs.f110.segments import F110_SUBTASKS, SEGMENTS

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "investigations" / "diagnose_f110.py"
_SPEC = importlib.util.spec_from_file_location("diagnose_f110", _PATH)
assert _SPEC is not None and _SPEC.loader is not None
diagnose = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(diagnose)


class GapFollower:
    """Steers towards the widest opening of the scan: completes some segments and crashes in others.

    Values come from an untrained ROSAC, which is all the diagnosis reads of them.
    """

    def __init__(self) -> None:
        self.rosac = ROSAC("MultiTaskPolicy", "RobustF110-v0", seed=0, policy_kwargs=dict(net_arch=[8, 8]))
        self.policy = self.rosac.policy
        self.num_timesteps = 0
        self.angles = np.asarray(beam_angles())

    def ent_coef_values(self):
        return self.rosac.ent_coef_values()

    def predict(self, obs, deterministic=True):
        smoothed = np.convolve(np.asarray(obs["observation"]), np.ones(61) / 61, mode="same")
        steering = self.angles[int(np.argmax(smoothed))] / np.deg2rad(20)
        return np.array([np.clip(steering, -1, 1)], dtype=np.float32), None


@pytest.fixture(scope="module")
def setup():
    return GapFollower(), gym.make("RobustF110-v0", max_episode_steps=-1)


def test_long_task_counts_add_up_and_crash_points_touch_a_wall(setup):
    model, env = setup
    stats = diagnose.long_task_stats(model, env, episodes=12, length=6, seed=0)
    segments = stats["segments"]
    completes = sum(s["complete"] for s in segments.values())
    assert completes > 0 and sum(s["crash"] for s in segments.values()) > 0
    for s in segments.values():
        assert s["complete"] + s["crash"] + s["timeout"] == s["attempts"]
    assert stats["mean_subtasks_completed"] == pytest.approx(completes / 12)
    # Every completion that is not the task's last is followed by a jump, whose value is recorded once.
    jumps = sum(v["n"] for v in stats["value_on_entry"].values())
    assert jumps == completes - round(stats["success_rate"] * 12)
    assert sum(stats["argmin_value_counts"].values()) == jumps
    for name, points in stats["crash_points"].items():
        assert len(points) == segments[name]["crash"]
        walls = SEGMENTS[F110_SUBTASKS.index(name)].wall_segments
        for x, y, previous in points:
            assert wall_distance(x, y, walls) <= CRASH_DISTANCE + 1e-6
            assert previous is None or 0 <= previous < len(F110_SUBTASKS)


def test_pair_table_accounts_for_every_episode(setup):
    model, env = setup
    table = diagnose.pair_table(model, env, episodes=2, seed=0)
    assert len(table) == len(F110_SUBTASKS) ** 2
    for cell in table.values():
        assert cell["preceding_failed"] + cell["complete"] + cell["crash"] + cell["timeout"] == cell["episodes"]
        assert cell["arrived"] == cell["episodes"] - cell["preceding_failed"]
    assert any(cell["arrived"] > 0 for cell in table.values())


def test_report_and_plot_are_written(setup, tmp_path):
    model, env = setup
    result = {
        "command": "test",
        "model": "gap follower",
        "num_timesteps": 0,
        "machine": "test",
        "wall_s": 0.0,
        "long_tasks": diagnose.long_task_stats(model, env, episodes=3, length=3, seed=1),
        "pairs": diagnose.pair_table(model, env, episodes=1, seed=1),
    }
    text = diagnose.markdown(result)
    assert "| straight |" in text and "preceding \\ current" in text
    diagnose.plot_crashes(result["long_tasks"], tmp_path / "crashes.png")
    assert (tmp_path / "crashes.png").read_bytes()[:4] == b"\x89PNG"

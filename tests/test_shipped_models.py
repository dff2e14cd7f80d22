"""The trained models shipped in ``benchmarks/results/models`` load on CPU and do what docs/f110.md says."""

from __future__ import annotations

from pathlib import Path

import pytest

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos.rosac import ROSAC
from robust_options.eval.evaluate import evaluate

MODELS = Path(__file__).resolve().parent.parent / "benchmarks" / "results" / "models"
F110_SEED0 = MODELS / "f110_rosac_seed0.zip"


@pytest.mark.skipif(not F110_SEED0.is_file(), reason="no shipped F1/10th model")
def test_the_shipped_f110_model_loads_on_cpu_and_drives_whole_tracks():
    assert F110_SEED0.stat().st_size <= 40 * 2**20  # the cap
    model = ROSAC.load(F110_SEED0, device="cpu")
    assert model.num_timesteps > 0 and model.subtask_names == ("straight", "left", "right", "sharp_left", "sharp_right")
    # Tracks of 10 segments, each next segment drawn at random (the full evaluation is in docs/f110.md).
    result = evaluate(model, "RobustF110-v0", "random", length=10, n_episodes=20, seed=123, progress_bar=False)
    assert result.success_rate >= 0.8, result

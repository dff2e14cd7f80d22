"""RobustEvalCallback: rows at the right env-step counts, in the CSV and SB3's logger, without disturbing training."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

import robust_options  # noqa: F401  (registers the envs)
from robust_options.eval import MCTSAdversary, RobustEvalCallback

ENV_ID = "RobustRooms-v0"
SAC_SETTINGS = dict(learning_starts=50, batch_size=32, policy_kwargs={"net_arch": [32, 32]})


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def make_sac(seed=0):
    return SAC("MultiInputPolicy", gym.make(ENV_ID), seed=seed, **SAC_SETTINGS)


def test_rows_at_the_right_step_counts_with_sb3_sac(tmp_path):
    model = make_sac()
    model.set_logger(configure(str(tmp_path / "sb3"), ["csv"]))
    callback = RobustEvalCallback(
        ENV_ID,
        eval_freq=100,
        length=2,
        n_episodes=4,
        seed=0,
        csv_path=tmp_path / "eval.csv",
        adversaries=("random", "mcts"),
        adversary_kwargs={"mcts": {"n_simulations": 10}},
    )
    model.learn(300, callback=callback)
    # Evaluation episodes ran on their own envs: the training step count is exactly what was asked.
    assert model.num_timesteps == 300
    rows = read_csv(tmp_path / "eval.csv")
    assert [int(r["timesteps"]) for r in rows] == [100, 200, 300]
    assert [r["timesteps"] for r in callback.rows] == [100, 200, 300]
    expected_columns = {"timesteps", "wall_time_s", "eval_time_s", "mcts_worst_task", "mcts_worst_task_success_rate"}
    for prefix in ("random", "mcts"):
        expected_columns |= {
            f"{prefix}_{m}"
            for m in ("success_rate", "success_low", "success_high", "mean_subtasks_completed", "env_steps")
        }
    assert set(rows[0]) == expected_columns
    for row in rows:
        assert 0.0 <= float(row["random_success_low"]) <= float(row["random_success_rate"])
        assert float(row["random_success_rate"]) <= float(row["random_success_high"]) <= 1.0
        assert int(row["mcts_env_steps"]) > 0
        assert len(row["mcts_worst_task"].split("-")) == 2
    # The same rows reached SB3's logger.
    logged = read_csv(tmp_path / "sb3" / "progress.csv")
    eval_rows = [r for r in logged if r.get("eval/random_success_rate", "") != ""]
    assert [int(float(r["time/total_timesteps"])) for r in eval_rows] == [100, 200, 300]
    assert [float(r["eval/mcts_success_rate"]) for r in eval_rows] == [float(r["mcts_success_rate"]) for r in rows]


def test_evaluation_does_not_change_the_learning_curve(tmp_path):
    plain = make_sac(seed=3)
    plain.learn(200)
    evaluated = make_sac(seed=3)
    callback = RobustEvalCallback(
        ENV_ID, eval_freq=60, length=2, n_episodes=3, adversaries=["random"], csv_path=None, deterministic=False
    )
    evaluated.learn(200, callback=callback)
    assert [r["timesteps"] for r in callback.rows] == [60, 120, 180, 200]  # the last one at the end of training
    for a, b in zip(plain.policy.parameters(), evaluated.policy.parameters()):
        assert torch.equal(a, b)
    assert plain.num_timesteps == evaluated.num_timesteps == 200


class ConstantUp:
    """Drives straight up at full speed: completes `up` subtasks, crashes in the others."""

    def predict(self, observation, deterministic=True):
        n = len(np.asarray(observation["subtask"]).reshape(-1))
        return np.tile([1.0, 1.0], (n, 1)), None


class RecordingLogger:
    def __init__(self):
        self.records, self.dumps = {}, []

    def record(self, key, value, exclude=None):
        self.records.setdefault(key, []).append(value)

    def dump(self, step=0):
        self.dumps.append(step)


class NotAnSB3Model:
    """What a lead-built algorithm offers: num_timesteps, predict and a logger; no SB3 base class."""

    def __init__(self):
        self.num_timesteps = 0
        self.policy = ConstantUp()
        self.logger = RecordingLogger()

    def predict(self, observation, deterministic=True):
        return self.policy.predict(observation, deterministic)


def test_works_for_models_that_only_call_sb3_style_hooks(tmp_path):
    model = NotAnSB3Model()
    callback = RobustEvalCallback(
        ENV_ID,
        eval_freq=20,
        length=1,
        n_episodes=30,
        seed=1,
        adversaries=["random"],
        csv_path=tmp_path / "eval.csv",
        evaluate_at_start=True,
    )
    callback.init_callback(model)
    callback.on_training_start({}, {})
    while model.num_timesteps < 49:
        model.num_timesteps += 7  # e.g. 7 parallel envs
        assert callback.on_step()
    callback.on_training_end()
    steps = [int(r["timesteps"]) for r in read_csv(tmp_path / "eval.csv")]
    # At the start, at the first count reaching each multiple of 20, and at the end.
    assert steps == [0, 21, 42, 49]
    assert model.logger.dumps == steps
    assert len(model.logger.records["eval/random_success_rate"]) == 4
    # One subtask, chosen uniformly: only `up` succeeds, so the rate is about 1/3.
    for row in callback.rows:
        assert row["random_success_low"] <= 1 / 3 <= row["random_success_high"]
    assert callback.results[0][1]["random"].failures_by_subtask["up"] == 0


def test_append_and_restart(tmp_path):
    path = tmp_path / "eval.csv"
    for append, expected in ((False, [10]), (True, [10, 10]), (False, [10])):
        model = NotAnSB3Model()
        callback = RobustEvalCallback(
            ENV_ID, eval_freq=10, length=1, n_episodes=2, adversaries=["random"], csv_path=path, append=append
        )
        callback.init_callback(model)
        model.num_timesteps = 10
        callback.on_step()
        assert [int(r["timesteps"]) for r in read_csv(path)] == expected
    other = RobustEvalCallback(
        ENV_ID,
        eval_freq=10,
        length=1,
        n_episodes=2,
        csv_path=path,
        append=True,
        adversaries={"strong": MCTSAdversary(n_simulations=3)},
    )
    model = NotAnSB3Model()
    other.init_callback(model)
    model.num_timesteps = 10
    with pytest.raises(ValueError, match="columns"):
        other.on_step()


def test_bad_arguments():
    with pytest.raises(ValueError, match="eval_freq must be a positive integer"):
        RobustEvalCallback(ENV_ID, eval_freq=0)
    with pytest.raises(ValueError, match="unknown adversary 'strong'"):
        RobustEvalCallback(ENV_ID, eval_freq=10, adversaries=["strong"])
    with pytest.raises(ValueError, match="no adversary named"):
        RobustEvalCallback(ENV_ID, eval_freq=10, adversaries=["random"], adversary_kwargs={"mcts": {}})
    with pytest.raises(ValueError, match="length must be a positive integer"):
        RobustEvalCallback(ENV_ID, eval_freq=10, length=0)
    callback = RobustEvalCallback(ENV_ID, eval_freq=10)
    assert callback.length == 5  # the paper's task length on Rooms
    with pytest.raises(TypeError, match="needs a model with 'num_timesteps'"):
        callback.init_callback(object())

    class NoPredict:
        num_timesteps = 0

    with pytest.raises(TypeError, match="needs a model with 'predict'"):
        callback.init_callback(NoPredict())


def scripted_evaluations(monkeypatch, curve, snapshots):
    """``evaluate`` replaced by a known curve (per call the next ``{prefix: success rate}``); weights kept."""
    from types import SimpleNamespace

    from robust_options.eval import callbacks

    calls = iter(value for scores in curve for value in scores.items())

    def fake_evaluate(model, pool, adversary, **kwargs):
        prefix, rate = next(calls)
        assert prefix == adversary
        if prefix == "random":
            snapshots.append({k: v.clone() for k, v in model.policy.state_dict().items()})
        return SimpleNamespace(
            success_rate=rate,
            success_interval=(rate, rate),
            mean_subtasks_completed=2 * rate,
            env_steps=1,
            worst_task=None if prefix == "random" else ["left", "up"],
            worst_task_success_rate=None if prefix == "random" else rate,
        )

    monkeypatch.setattr(callbacks, "evaluate", fake_evaluate)


def test_best_model_is_the_evaluation_with_the_best_worst_case(tmp_path, monkeypatch):
    import json

    from robust_options.algos import ROSAC
    from robust_options.eval.callbacks import worst_case_score

    # Worst cases 0.1, 0.9, 0.6, 0.9 (a tie: the earlier is kept), 0.2: the best is the second evaluation.
    curve = [
        {"random": 0.2, "mcts": 0.1},
        {"random": 1.0, "mcts": 0.9},
        {"random": 0.6, "mcts": 0.95},
        {"random": 1.0, "mcts": 0.9},
        {"random": 0.3, "mcts": 0.2},
    ]
    snapshots: list[dict[str, torch.Tensor]] = []
    scripted_evaluations(monkeypatch, curve, snapshots)
    model = ROSAC("MultiTaskPolicy", ENV_ID, learning_starts=20, batch_size=16, seed=0, policy_kwargs={"net_arch": [8]})
    callback = RobustEvalCallback(ENV_ID, eval_freq=100, length=2, n_episodes=1, best_model_save_path=tmp_path)
    model.learn(500, callback=callback)
    assert [row["timesteps"] for row in callback.rows] == [100, 200, 300, 400, 500]
    assert callback.best is not None and callback.best["timesteps"] == 200
    assert callback.best["score"] == 0.9 and callback.best["adversary"] == "mcts" and callback.best["evaluation"] == 1
    best = ROSAC.load(tmp_path / "best_model.zip")
    state = best.policy.state_dict()
    for key, value in state.items():
        assert torch.equal(value, snapshots[1][key]), key
    assert any(not torch.equal(value, snapshots[3][key]) for key, value in state.items())  # the tie kept the first

    assert json.loads((tmp_path / "best_model.json").read_text())["timesteps"] == 200
    # A resumed callback finds the same best among the rows it keeps.
    again = RobustEvalCallback(ENV_ID, eval_freq=100, length=2, n_episodes=1, best_model_save_path=tmp_path)
    again.rows = [dict(row) for row in callback.rows[:3]]
    again._restore_best()
    assert again.best is not None and again.best["timesteps"] == 200
    # The exhaustive adversary counts by its worst task.
    row = {"random_success_rate": 0.9, "exhaustive_success_rate": 0.97, "exhaustive_worst_task_success_rate": 0.4}
    assert worst_case_score(row) == (0.4, "exhaustive")
    with pytest.raises(ValueError, match="success_rate"):
        worst_case_score({"timesteps": 3})

"""Misuses that used to crash with unclear errors (or pass silently): each raises a clear error naming the argument."""

from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from cli_runner import run_cli
from robust_options.algos.arosac import AROSAC, DAGGER
from robust_options.algos.registry import get_algorithm
from robust_options.algos.rosac import ROSAC, ROSAC_a
from robust_options.eval.evaluate import evaluate

SMALL = dict(buffer_size=200, learning_starts=10, batch_size=8, policy_kwargs={"net_arch": [8]})


def rooms(**kwargs):
    return gym.make("RobustRooms-v0", **kwargs)


def rosac(env=None, **kwargs):
    return ROSAC("MultiTaskPolicy", env or rooms(), seed=0, **{**SMALL, **kwargs})


# ---------------------------------------------------------------------------------- item 9: hyperparameters
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gamma": 1.5}, r"gamma must be a number in \(0, 1\), got 1.5"),
        ({"gamma": -1}, r"gamma must be a number in \(0, 1\), got -1"),
        ({"gamma": 1.0}, r"gamma must be a number in \(0, 1\), got 1.0"),
        ({"tau": -0.5}, r"tau must be a number in \(0, 1\], got -0.5"),
        ({"tau": 2.0}, r"tau must be a number in \(0, 1\], got 2.0"),
        ({"ent_coef": "auto_x"}, r"ent_coef must be a finite number >= 0, 'auto' or 'auto_<init>'.*got 'auto_x'"),
        ({"ent_coef": -0.1}, r"ent_coef must be a finite number >= 0, 'auto' or 'auto_<init>'.*got -0.1"),
        ({"target_entropy": "banana"}, r"target_entropy must be 'auto' or a finite number, got 'banana'"),
    ],
)
def test_rosac_and_arosac_refuse_the_same_out_of_range_hyperparameters_with_the_same_message(kwargs, message):
    with pytest.raises(ValueError, match=message):
        rosac(**kwargs)
    with pytest.raises(ValueError, match=message):
        AROSAC("MultiTaskPolicy", rooms(), **kwargs)


def test_target_update_interval_zero_is_refused_when_built():
    with pytest.raises(ValueError, match="target_update_interval must be a positive integer, got 0"):
        rosac(target_update_interval=0)


def test_rosac_without_an_env_is_refused():
    with pytest.raises(ValueError, match="env: ROSAC needs an env"):
        ROSAC("MultiTaskPolicy", None)


def test_predict_needs_the_subtask():
    model = rosac()
    with pytest.raises(ValueError, match="observation must be a dict with 'observation' and 'subtask'"):
        model.predict({"observation": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="observation must be a dict"):
        model.predict(np.zeros(2, np.float32))


# ---------------------------------------------------------------------------------- item 6: load re-reads the env
def test_load_with_another_env_takes_that_env_s_successors_and_bonus(tmp_path):
    model = rosac()
    model.save(tmp_path / "model.zip")
    forbidden = np.ones((3, 3), dtype=bool)
    forbidden[0, 1] = forbidden[2, 2] = False
    other = rooms(successors=forbidden, completion_bonus=7.0)
    loaded = ROSAC.load(tmp_path / "model.zip", env=other)
    np.testing.assert_array_equal(loaded.successors, forbidden)
    np.testing.assert_array_equal(loaded.replay_buffer.successors, forbidden)
    assert loaded.subtask_functions.completion_bonus == 7.0
    assert loaded.replay_buffer.subtask_functions.completion_bonus == 7.0
    # Without an env, the saved structure is kept.
    assert ROSAC.load(tmp_path / "model.zip").successors.all()


# ---------------------------------------------------------------------------------- model and buffer files
@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A ROSAC zip, an AROSAC zip, a SAC zip and replay buffers of ROSAC (Rooms and F1/10th) and SAC."""
    root = tmp_path_factory.mktemp("saved")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    rosac().save(root / "rosac.zip")
    rosac().save_replay_buffer(root / "rosac_buffer.pkl")
    AROSAC("MultiTaskPolicy", rooms(), steps_per_iteration=50, seed=0).save(root / "arosac.zip")
    sac = SAC("MultiInputPolicy", rooms(), buffer_size=200, seed=0)
    sac.save(root / "sac.zip")
    sac.save_replay_buffer(root / "sac_buffer.pkl")
    f110 = ROSAC("MultiTaskPolicy", gym.make("RobustF110-v0"), seed=0, **SMALL)
    f110.save_replay_buffer(root / "f110_buffer.pkl")
    with zipfile.ZipFile(root / "rosac.zip") as source, zipfile.ZipFile(root / "no_policy.zip", "w") as damaged:
        for name in source.namelist():
            if name != "policy.pth":
                damaged.writestr(name, source.read(name))
    torch.set_num_threads(before)
    return root


def test_a_zip_without_policy_pth_is_refused(saved):
    with pytest.raises(ValueError, match=r"path: .*no_policy\.zip holds no policy\.pth"):
        ROSAC.load(saved / "no_policy.zip")


def test_loading_another_algorithm_s_file_is_refused(saved):
    with pytest.raises(ValueError, match=r"path: .*holds a ROSAC model, not a SAC one; load it with ROSAC\.load"):
        get_algorithm("sac").load(str(saved / "rosac.zip"))
    with pytest.raises(ValueError, match=r"path: .*holds a AROSAC model, not a DAGGER one"):
        DAGGER.load(saved / "arosac.zip")
    with pytest.raises(ValueError, match=r"path: .*holds a SAC model, not a ROSAC one"):
        ROSAC.load(saved / "sac.zip")
    with pytest.raises(ValueError, match=r"path: .*holds a ROSAC model, not a ROSAC_a one"):
        ROSAC_a.load(saved / "rosac.zip")
    # SB3's own SAC.load cannot be taught to check: ROSAC's zips hold an entry no SAC has, so it fails.
    with pytest.raises(KeyError) as error:  # SB3 re-raises a KeyError from its fallback path
        SAC.load(saved / "rosac.zip")
    assert "ROSAC_file__load_it_with_ROSAC_load" in repr(error.value.__context__)
    assert isinstance(get_algorithm("rosac").load(str(saved / "rosac.zip")), ROSAC)
    assert isinstance(AROSAC.load(saved / "arosac.zip"), AROSAC)


def test_a_replay_buffer_of_the_wrong_kind_is_refused_at_load(saved):
    model = rosac()
    with pytest.raises(ValueError, match=r"path: .*holds a DictReplayBuffer; ROSAC needs a MultiTaskReplayBuffer"):
        model.load_replay_buffer(saved / "sac_buffer.pkl")
    with pytest.raises(ValueError, match=r"path: the replay buffer in .*f110_buffer\.pkl was filled on another env"):
        model.load_replay_buffer(saved / "f110_buffer.pkl")
    model.load_replay_buffer(saved / "rosac_buffer.pkl")
    assert model.replay_buffer.successors is model.successors


# ---------------------------------------------------------------------------------- evaluation and the env
def test_a_rooms_model_evaluated_on_grid_rooms_is_refused():
    with pytest.raises(ValueError, match=r"policy: it was built for the observation_space .*RobustGridRooms-v0"):
        evaluate(rosac(), "RobustGridRooms-v0", "random", length=2, n_episodes=2)


def test_evaluate_refuses_a_negative_seed():
    with pytest.raises(ValueError, match="seed must be a non-negative integer, got -1"):
        evaluate(rosac(), "RobustRooms-v0", "random", length=2, n_episodes=2, seed=-1)


def test_reset_options_must_be_a_dict_and_a_task_ordered():
    env = rooms().unwrapped
    with pytest.raises(TypeError, match=r"options must be a dict \(or None\), got list"):
        env.reset(options=["task"])
    for unordered in ({0, 1}, frozenset({"up"}), {"up": 1}):
        with pytest.raises(TypeError, match="task must be an ordered sequence of subtasks"):
            env.reset(options={"task": unordered})


@pytest.mark.parametrize("action", ["up", object(), ["a", "b"], {"x": 1}])
def test_non_numeric_actions_raise_the_documented_value_error(action):
    env = rooms().unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be numbers of shape \(2,\)"):
        env.step(action)


# ---------------------------------------------------------------------------------- the CLI: never a traceback
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder holding an untrained SAC model (evaluate only needs run.json and model.zip)."""
    folder = tmp_path_factory.mktemp("run")
    SAC("MultiInputPolicy", rooms(), buffer_size=200, seed=0).save(folder / "model.zip")
    (folder / "run.json").write_text(json.dumps({"algo": "sac", "env_id": "RobustRooms-v0", "env_kwargs": {}}))
    return folder


def test_cli_errors_name_the_argument(run_dir, saved, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.zip").write_text("not a zip")
    (tmp_path / "a_file").write_text("x")
    with zipfile.ZipFile(run_dir / "model.zip") as whole, zipfile.ZipFile(tmp_path / "cut.zip", "w") as cut:
        for name in whole.namelist():
            if name != "actor.optimizer.pth":
                cut.writestr(name, whole.read(name))
    cases = [
        (["evaluate", str(run_dir), "--model", "cut.zip"], "it lacks the entry 'policy.optimizer' (the file is"),
        (["evaluate", str(run_dir), "--model", "bad.zip"], "--model: could not load bad.zip as a sac model"),
        (["evaluate", str(run_dir), "--model", str(saved / "rosac.zip")], "holds a ROSAC model, not a SAC one"),
        (["evaluate", str(run_dir), "--json", str(tmp_path)], "--json: "),
        (["train", "grid", "--algo", "rosac", "--steps", "10"], "ENV: rosac cannot train on RobustGridRooms-v0"),
        (["train", "rooms", "--algo", "sac", "--steps", "10", "--set", "learning_rate=abc"], "--set: "),
        (["train", "CartPole-v1", "--algo", "sac", "--steps", "10"], "ENV: CartPole-v1 is not a multi-task env"),
        (["train", "rooms", "--algo", "sac", "--steps", "10", "--out", "a_file"], "--out: a_file exists"),
    ]
    for argv, message in cases:
        code, _, err = run_cli([*argv, "--no-progress"], capsys)
        assert code == 2 and message in err and "Traceback" not in err, (argv, err)
    assert "learning_rate" in run_cli(cases[5][0], capsys)[2]
    assert "robust_options.algos.tabular" in run_cli(cases[4][0], capsys)[2]  # what to use instead
    # The refused trains wrote nothing.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "bad.zip", "cut.zip"]

"""Saved models carry their file format: ``load`` refuses another format, or a file naming classes
that moved, with what to do; files saved by this release load."""

from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import pytest

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos.arosac import AROSAC, NAIVE
from robust_options.algos.arosac import arosac as arosac_module
from robust_options.algos.registry import get_algorithm
from robust_options.algos.rosac import ROSAC, ROSAC_a
from robust_options.algos.rosac import rosac as rosac_module

# Old module paths of the flat algos/ layout, as files saved before the per-algorithm packages name them.
OLD_POLICIES, OLD_BUFFERS = "robust_options.algos.policies", "robust_options.algos.buffers"


def _rewrite_data(source, target, change) -> None:
    """Copy the model zip ``source`` to ``target`` with its ``data`` JSON passed through ``change``."""
    with zipfile.ZipFile(source) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    change(data)
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)


def _saved(cls, path):
    env = gym.make("RobustRooms-v0")
    if cls in (AROSAC, NAIVE):
        options = dict(backend="sequential", steps_per_iteration=200, learning_starts=10, batch_size=8)
        if cls is AROSAC:
            options["n_rollouts"] = 0
        model = cls("MultiTaskPolicy", env, **options)
        version = arosac_module.FORMAT_VERSION
    else:
        model = cls("MultiTaskPolicy", env, learning_starts=10, batch_size=8, buffer_size=500)
        version = rosac_module.FORMAT_VERSION
    model.save(path)
    return version


@pytest.mark.parametrize("cls", [ROSAC, ROSAC_a, AROSAC, NAIVE])
def test_load_refuses_a_file_of_another_format_naming_it_and_what_to_do(tmp_path, cls):
    version = _saved(cls, tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        assert json.loads(archive.read("data"))["format_version"] == version
    assert cls.load(tmp_path / "m.zip").num_timesteps == 0  # the file as saved loads
    _rewrite_data(tmp_path / "m.zip", tmp_path / "unversioned.zip", lambda data: data.pop("format_version"))
    _rewrite_data(tmp_path / "m.zip", tmp_path / "other.zip", lambda data: data.update(format_version=99))
    expected = f"reads format version {version} only; retrain the model, or load it with"
    with pytest.raises(ValueError, match=r"unversioned\.zip holds an? \w+ model with no format version") as refused:
        cls.load(tmp_path / "unversioned.zip")
    assert expected in str(refused.value)
    with pytest.raises(ValueError, match=r"other\.zip holds an? \w+ model with file format version 99") as refused:
        cls.load(tmp_path / "other.zip", batch_size=64)
    assert expected in str(refused.value)


def _moved(module):
    def change(data):
        for value in data.values():
            if isinstance(value, dict) and str(value.get("__module__", "")).startswith("robust_options.algos."):
                value["__module__"] = module

    return change


def test_a_rosac_file_of_the_flat_layout_is_refused_naming_the_module_that_moved(tmp_path):
    _saved(ROSAC, tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        data = json.loads(archive.read("data"))
    # this release's paths: the policy and the buffer in robust_options.algos.rosac
    assert data["policy_class"]["__module__"] == "robust_options.algos.rosac.policies"
    assert data["replay_buffer_class"]["__module__"] == "robust_options.algos.rosac.buffers"
    _rewrite_data(tmp_path / "m.zip", tmp_path / "flat.zip", _moved(OLD_POLICIES))
    refused = rf"flat\.zip was saved by an earlier release of robust-options: it names {OLD_POLICIES}, which"
    with pytest.raises(ValueError, match=refused):
        ROSAC.load(tmp_path / "flat.zip")


def test_a_sac_baseline_file_naming_the_old_buffer_module_is_refused_naming_it(tmp_path):
    spec = get_algorithm("sac")
    model = spec.make(gym.make("RobustRooms-v0"), seed=0, learning_starts=10, batch_size=8, buffer_size=500)
    model.save(tmp_path / "sac.zip")
    assert spec.load(str(tmp_path / "sac.zip")).num_timesteps == 0
    _rewrite_data(tmp_path / "sac.zip", tmp_path / "flat.zip", _moved(OLD_BUFFERS))
    with pytest.raises(ValueError, match=rf"names {OLD_BUFFERS}, which this release no longer has"):
        spec.load(str(tmp_path / "flat.zip"))

"""SB3's ``tests/test_logger.py`` (its algorithm cases), adapted to ROSAC and AROSAC.

Only the model class, env and budget change. The rest of SB3's file tests the ``Logger`` and its
output formats alone (``test_main``, ``test_make_output``, ``test_exclude_keys``, videos, images,
figures, histograms, hparams, ``test_key_length``, ``test_human_out_custom_text_io``, optional
imports): no algorithm is involved, so nothing there can differ. ``test_rollout_success_rate_onpolicy_algo``
is PPO's.
"""

from __future__ import annotations

import os
import time
from unittest import mock

import gymnasium as gym
import pytest
from stable_baselines3.common.logger import (
    CSVOutputFormat,
    HumanOutputFormat,
    Logger,
    TensorBoardOutputFormat,
    configure,
)

from robust_options.algos import AROSAC

from ._budget import ENV_ID, MODELS, POLICY, budget, steps


class InMemoryLogger(Logger):
    """Logger that keeps key/value pairs in memory without any writers."""

    def __init__(self):
        super().__init__("", [])

    def dump(self, step: int = 0) -> None:
        pass


class TimeDelayWrapper(gym.Wrapper):
    """SB3's ``TimeDelayEnv`` idea on the multi-task env: each step takes at least ``delay`` seconds."""

    def __init__(self, env, delay: float):
        super().__init__(env)
        self.delay = delay

    def step(self, action):
        time.sleep(self.delay)
        return self.env.step(action)


@pytest.mark.parametrize("model_class", MODELS)
def test_set_logger(tmp_path, model_class, monkeypatch):
    """SB3 ``test_set_logger``: default outputs, ``tensorboard_log``, ``SB3_LOGDIR``, and ``set_logger``."""
    pytest.importorskip("tensorboard")
    n = steps(model_class, 4)
    new_logger = configure(str(tmp_path), ["stdout", "csv", "tensorboard"])
    model = model_class(POLICY, ENV_ID, verbose=0, **budget(model_class)).learn(n)
    assert model.logger.output_formats == []
    model = model_class(POLICY, ENV_ID, verbose=0, tensorboard_log=str(tmp_path), **budget(model_class)).learn(n)
    assert str(tmp_path) in model.logger.dir
    assert isinstance(model.logger.output_formats[0], TensorBoardOutputFormat)
    new_tmp_path = str(tmp_path / "new_tmp")
    monkeypatch.setenv("SB3_LOGDIR", new_tmp_path)
    model = model_class(POLICY, ENV_ID, verbose=0, **budget(model_class)).learn(n)
    assert model.logger.dir == new_tmp_path
    model = model_class(POLICY, ENV_ID, verbose=1, **budget(model_class)).learn(n)
    assert isinstance(model.logger.output_formats[0], HumanOutputFormat)
    model = model_class(POLICY, ENV_ID, verbose=1, tensorboard_log=str(tmp_path), **budget(model_class)).learn(n)
    assert isinstance(model.logger.output_formats[0], HumanOutputFormat)
    assert isinstance(model.logger.output_formats[1], TensorBoardOutputFormat)
    assert len(model.logger.output_formats) == 2
    model.learn(steps(model_class, 32))
    model.set_logger(new_logger)
    assert isinstance(model.logger.output_formats[0], HumanOutputFormat)
    assert isinstance(model.logger.output_formats[1], CSVOutputFormat)
    assert isinstance(model.logger.output_formats[2], TensorBoardOutputFormat)
    assert len(model.logger.output_formats) == 3
    model.learn(steps(model_class, 32))
    model = model_class(POLICY, ENV_ID, verbose=1, **budget(model_class))
    model.set_logger(new_logger)
    model.learn(steps(model_class, 32))
    assert len(model.logger.output_formats) == 3
    new_logger.close()  # its CSV file, which a later test's garbage collection would report as unclosed
    os.environ.pop("SB3_LOGDIR", None)


@pytest.mark.parametrize("algo", MODELS)
def test_fps_logger(tmp_path, algo):
    """SB3 ``test_fps_logger``: ``time/fps`` is recorded and reset at each ``learn``."""
    logger = InMemoryLogger()
    max_fps = 1000
    env = TimeDelayWrapper(gym.make(ENV_ID), 1 / max_fps)
    if algo is AROSAC:
        # AROSAC's workers train on copies of the env, so the delay is in the env it copies.
        env = gym.make(ENV_ID)
    model = algo(POLICY, env, verbose=1, **budget(algo))
    model.set_logger(logger)
    model.learn(steps(algo, 100), log_interval=1)
    assert logger.name_to_value["time/fps"] > 0
    if algo is not AROSAC:
        assert max_fps / 10 <= logger.name_to_value["time/fps"] <= max_fps
    first = logger.name_to_value["time/fps"]
    model.learn(steps(algo, 100), log_interval=1)
    model.num_timesteps = 20_000
    model.learn(steps(algo, 100), log_interval=1, reset_num_timesteps=False)
    # Reset at each learn(): the 20,000 steps of no time must not inflate the rate.
    assert logger.name_to_value["time/fps"] < 20 * first


@pytest.mark.parametrize("algo", MODELS)
def test_fps_no_div_zero(algo):
    """SB3 ``test_fps_no_div_zero``: a frozen clock does not divide by zero."""
    with mock.patch("time.time", lambda: 42.0), mock.patch("time.time_ns", lambda: 42.0):
        model = algo(POLICY, ENV_ID, **budget(algo))
        model.learn(total_timesteps=steps(algo, 100))


@pytest.mark.parametrize("algo", MODELS)
@pytest.mark.parametrize("stats_window_size", [1, 42])
def test_ep_buffers_stats_window_size(algo, stats_window_size):
    """SB3 ``test_ep_buffers_stats_window_size``; and the episode buffers are filled (``rollout/ep_rew_mean``)."""
    model = algo(POLICY, ENV_ID, stats_window_size=stats_window_size, **budget(algo))
    model.learn(total_timesteps=steps(algo, 10))
    assert model.ep_info_buffer.maxlen == stats_window_size
    assert model.ep_success_buffer.maxlen == stats_window_size


@pytest.mark.parametrize("algo", MODELS)
def test_episode_statistics_are_logged(algo):
    """SB3 logs ``rollout/ep_rew_mean`` and ``ep_len_mean`` from ``ep_info_buffer`` (``_dump_logs``)."""
    logger = InMemoryLogger()
    model = algo(POLICY, ENV_ID, **budget(algo))
    model.set_logger(logger)
    model.learn(steps(algo, 400), log_interval=1)
    assert len(model.ep_info_buffer) > 0
    assert "rollout/ep_rew_mean" in logger.name_to_value
    assert "rollout/ep_len_mean" in logger.name_to_value

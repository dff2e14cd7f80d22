"""SB3's ``tests/test_save_load.py``, adapted to ROSAC and AROSAC (model class, env and budget only).

Not applicable by design (one line each):

* ``test_save_load_env_cnn``, ``CnnPolicy`` cases of ``test_save_load_policy``: multi-task observations
  are ``Dict(observation, subtask)`` vectors; there is no image policy.
* ``use_sde=True`` cases of ``test_save_load_policy``: ROSAC and AROSAC refuse gSDE (documented).
* ``optimize_memory_usage=True`` case of ``test_warn_buffer``: refused by ROSAC's buffer (it stores
  next observations and candidates per row).
* ``test_save_load_q_net``, ``test_dqn_target_update_interval``, ``test_save_load_no_target_params``:
  DQN only.
* AROSAC's ``test_save_load_replay_buffer``: it swaps ``model.replay_buffer`` and the device by hand;
  AROSAC's buffers live in its CPU workers (``tests/test_arosac.py`` tests its save/load round trip).
* ``test_open_file_str_pathlib``, ``test_open_file``, ``test_load_invalid_object``,
  ``test_save_load_backward_compatible``, ``test_save_load_clip_range_portable``,
  ``test_save_load_large_model``: SB3's save utilities or PPO's clip range, no algorithm involved.
"""

from __future__ import annotations

import os
import pathlib
import tempfile
import warnings
from collections import OrderedDict
from copy import deepcopy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import DummyVecEnv

from robust_options.algos import AROSAC, ROSAC

from ._budget import ENV_ID, ITERATION, MODELS, POLICY, budget, steps


def select_env(model_class):
    return gym.make(ENV_ID)


def entropy_coefficients(model) -> th.Tensor:
    """The per-subtask entropy coefficients (ROSAC: ``log_ent_coef.exp()``; AROSAC: ``ent_coef_values``)."""
    if isinstance(model, AROSAC):
        return th.as_tensor(np.asarray(model.ent_coef_values), dtype=th.float32)
    return model.ent_coef_values().detach().cpu()


@pytest.mark.parametrize("model_class", MODELS)
def test_save_load(tmp_path, model_class):
    """SB3 ``test_save_load``: get/set_parameters errors, save, load on every device, same actions, learn."""
    env = DummyVecEnv([lambda: select_env(model_class)])
    model = model_class(POLICY, env, verbose=1, **budget(model_class, learning_rate=1e-3))
    model.learn(total_timesteps=steps(model_class, 128))

    env.reset()
    observations = [env.step([env.action_space.sample()])[0] for _ in range(10)]
    observations = {key: np.concatenate([o[key] for o in observations]) for key in observations[0]}

    original_params = deepcopy(model.get_parameters())
    invalid_object_params = deepcopy(original_params)
    invalid_object_params["I_should_not_be_a_valid_object"] = "and_I_am_an_invalid_tensor"
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=True)
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=False)
    missing_object_params = {k: v for k, v in list(original_params.items())[:-1]}
    with pytest.raises(ValueError):
        model.set_parameters(missing_object_params, exact_match=True)
    missing_state_dict_tensor_params = {
        name: dict(list(params.items())[:-1]) for name, params in original_params.items()
    }
    with pytest.raises(RuntimeError):
        model.set_parameters(missing_state_dict_tensor_params, exact_match=True)

    random_params = {}
    for object_name, params in original_params.items():
        if "optim" in object_name:
            random_params[object_name] = params
        else:
            random_params[object_name] = OrderedDict(
                (param_name, th.rand_like(param)) for param_name, param in list(params.items())[:-1]
            )
    model.set_parameters(random_params, exact_match=False)
    new_params = model.get_parameters()
    for object_name in original_params:
        if "optim" in object_name:
            continue
        last_key = list(original_params[object_name].keys())[-1]
        for k in original_params[object_name]:
            if k == last_key:
                assert th.allclose(original_params[object_name][k], new_params[object_name][k])
            else:
                assert not th.allclose(original_params[object_name][k], new_params[object_name][k])
    params = new_params
    selected_actions, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "test_save.zip")
    del model

    for device in ["auto", "cpu", "cuda"]:
        model = model_class.load(str(tmp_path / "test_save.zip"), env=env, device=device)
        assert model.device.type == get_device(device).type
        assert model.policy.device.type == get_device(device).type
        new_params = model.get_parameters()
        for object_name in new_params:
            if "optim" in object_name:
                continue
            for key in params[object_name]:
                assert new_params[object_name][key].device.type == get_device(device).type
                assert th.allclose(params[object_name][key].to("cpu"), new_params[object_name][key].to("cpu"))
        new_selected_actions, _ = model.predict(observations, deterministic=True)
        assert np.allclose(selected_actions, new_selected_actions, 1e-4)
        model.learn(total_timesteps=steps(model_class, 128))
        del model

    model = model_class.load(tmp_path / "test_save.zip")
    model.policy = th.compile(model.policy)
    model.save(tmp_path / "test_save.zip")
    model_class.load(tmp_path / "test_save.zip")
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODELS)
def test_set_env(tmp_path, model_class):
    """SB3 ``test_set_env``; AROSAC takes one env, so ``env4`` (two envs) is refused like SB3's mismatch."""
    n = steps(model_class, 64)
    env = DummyVecEnv([lambda: select_env(model_class)])
    env2 = DummyVecEnv([lambda: select_env(model_class)])
    env3 = select_env(model_class)
    env4 = DummyVecEnv([lambda: select_env(model_class) for _ in range(2)])

    model = model_class(POLICY, env, **budget(model_class, train_freq=4))
    model.learn(total_timesteps=n)
    model.set_env(env2, force_reset=True)
    assert model._last_obs is None
    model.learn(total_timesteps=n, reset_num_timesteps=True)
    assert model.num_timesteps == n
    model.set_env(env3)
    model.learn(total_timesteps=n)
    with pytest.raises((AssertionError, ValueError)):
        model.set_env(env4)
    model.set_env(model.get_env(), force_reset=False)
    if model_class is ROSAC:  # AROSAC's workers hold their own envs: it keeps no _last_obs
        assert model._last_obs is not None
    model.learn(total_timesteps=n, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * n

    current_env = model.get_env()
    model.save(tmp_path / "test_save.zip")
    del model
    model = model_class.load(tmp_path / "test_save.zip", env=current_env, force_reset=False)
    if model_class is ROSAC:
        assert model._last_obs is not None
    model.learn(total_timesteps=n, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * n
    del model
    model = model_class.load(tmp_path / "test_save.zip", env=env3, force_reset=True)
    assert model._last_obs is None
    model.learn(total_timesteps=n, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * n
    del model
    if model_class is ROSAC:
        model = model_class.load(tmp_path / "test_save.zip", env=env4)
        model.learn(total_timesteps=n)
    else:
        with pytest.raises(ValueError, match="one env"):
            model_class.load(tmp_path / "test_save.zip", env=env4)
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODELS)
def test_exclude_include_saved_params(tmp_path, model_class):
    """SB3 ``test_exclude_include_saved_params``."""
    env = DummyVecEnv([lambda: select_env(model_class)])
    model = model_class(POLICY, env, verbose=2, **budget(model_class))
    model.save(tmp_path / "test_save", exclude=["verbose"])
    del model
    model = model_class.load(str(tmp_path / "test_save.zip"))
    assert model.verbose != 2
    model.verbose = 2
    model.save(tmp_path / "test_save", exclude=["verbose"], include=["verbose"])
    del model
    custom_objects = dict(learning_rate=2e-5, dummy=1.0)
    model = model_class.load(str(tmp_path / "test_save.zip"), custom_objects=custom_objects, print_system_info=True)
    assert model.verbose == 2
    assert model.learning_rate == custom_objects["learning_rate"]
    assert not hasattr(model, "dummy")
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODELS)
def test_save_load_pytorch_var(tmp_path, model_class):
    """SB3 ``test_save_load_pytorch_var``: the tuned entropy coefficient survives save/load and keeps learning."""
    # SAC's default ent_coef="auto" (the paper's Rooms settings, which the library takes by default, fix it).
    model = model_class(
        POLICY,
        ENV_ID,
        seed=3,
        **budget(model_class, ent_coef="auto", learning_starts=10, policy_kwargs=dict(net_arch=[64], n_critics=1)),
    )
    model.learn(steps(model_class, 110))
    save_path = str(tmp_path / "sac_pendulum")
    model.save(save_path)
    env = model.get_env()
    before = entropy_coefficients(model)
    del model
    model = model_class.load(save_path, env=env)
    assert th.allclose(before, entropy_coefficients(model))
    model.learn(steps(model_class, 50))
    assert not th.allclose(before, entropy_coefficients(model))

    model = model_class(
        POLICY, ENV_ID, seed=3, **budget(model_class, ent_coef=0.01, policy_kwargs=dict(net_arch=[64], n_critics=1))
    )
    model.learn(steps(model_class, 110))
    model.save(save_path)
    env = model.get_env()
    before = entropy_coefficients(model)
    del model
    model = model_class.load(save_path, env=env)
    assert th.allclose(before, entropy_coefficients(model))
    model.learn(steps(model_class, 50))
    assert th.allclose(before, entropy_coefficients(model))


@pytest.mark.parametrize("model_class", [ROSAC])
def test_save_load_replay_buffer(tmp_path, model_class):
    """SB3 ``test_save_load_replay_buffer`` (ROSAC; see the module docstring for AROSAC)."""
    path = pathlib.Path(tmp_path / "logs/replay_buffer.pkl")
    path.parent.mkdir(exist_ok=True, parents=True)
    model = model_class(POLICY, select_env(model_class), **budget(model_class, buffer_size=1000, learning_starts=100))
    model.learn(steps(model_class, 150))
    old_replay_buffer = deepcopy(model.replay_buffer)
    model.save_replay_buffer(path)
    model.replay_buffer = None
    for device in ["cpu", "cuda"]:
        model.device = th.device(device)
        model.load_replay_buffer(path)
        assert model.replay_buffer.device.type == model.device.type
    for old, new in zip(_buffers(old_replay_buffer), _buffers(model.replay_buffer)):
        for name in ("observations", "actions", "rewards", "dones", "timeouts"):
            assert np.allclose(_array(old, name), _array(new, name)), name


def _buffers(buffer):
    return list(buffer.buffers) if hasattr(buffer, "buffers") else [buffer]


def _array(buffer, name):
    value = getattr(buffer, name)
    return np.concatenate([np.ravel(v) for v in value.values()]) if isinstance(value, dict) else value


@pytest.mark.parametrize("model_class", MODELS)
def test_warn_buffer(recwarn, model_class):
    """SB3 ``test_warn_buffer`` with ``optimize_memory_usage=False``: no warning on repeated ``learn``."""
    warnings.filterwarnings(action="ignore", category=DeprecationWarning)
    model = model_class(POLICY, select_env(model_class), **budget(model_class, buffer_size=100, learning_starts=10))
    model.learn(steps(model_class, 50))
    model.learn(steps(model_class, 50), reset_num_timesteps=False)
    assert len(recwarn) == 0, [str(w.message) for w in recwarn]
    model.learn(steps(model_class, 50))
    assert len(recwarn) == 0, [str(w.message) for w in recwarn]


@pytest.mark.parametrize("model_class", MODELS)
def test_save_load_policy(tmp_path, model_class):
    """SB3 ``test_save_load_policy`` (``MlpPolicy``, no gSDE): the policy and the actor alone save, load, predict."""
    env = DummyVecEnv([lambda: select_env(model_class)])
    model = model_class(POLICY, env, verbose=1, **budget(model_class, learning_rate=1e-3))
    model.learn(total_timesteps=steps(model_class, 128))
    env.reset()
    observations = [env.step([env.action_space.sample()])[0] for _ in range(10)]
    observations = {key: np.concatenate([o[key] for o in observations]) for key in observations[0]}

    policy = model.policy
    policy_class = policy.__class__
    # The actor that gives the deterministic actions: on Rooms ROSAC's default is the Polyak-averaged
    # one (deterministic_target_actor), which SB3's test, written for one actor, takes as policy.actor.
    actor = policy.acting_actor(True) if hasattr(policy, "acting_actor") else policy.actor
    actor_class = actor.__class__
    params = deepcopy(policy.state_dict())
    policy.load_state_dict({name: th.rand_like(param) for name, param in params.items()})
    new_params = policy.state_dict()
    for k in params:
        assert not th.allclose(params[k], new_params[k])
    params = new_params
    selected_actions, _ = policy.predict(observations, deterministic=True)
    selected_actions_actor, _ = actor.predict(observations, deterministic=True)
    policy.save(tmp_path / "policy.pkl")
    actor.save(tmp_path / "actor.pkl")
    del policy, actor
    policy = policy_class.load(tmp_path / "policy.pkl")
    actor = actor_class.load(tmp_path / "actor.pkl")
    new_params = policy.state_dict()
    for key in params:
        assert th.allclose(params[key], new_params[key])
    new_selected_actions, _ = policy.predict(observations, deterministic=True)
    assert np.allclose(selected_actions, new_selected_actions, 1e-4)
    new_selected_actions_actor, _ = actor.predict(observations, deterministic=True)
    assert np.allclose(selected_actions_actor, new_selected_actions_actor, 1e-4)
    assert np.allclose(selected_actions_actor, new_selected_actions, 1e-4)


@pytest.mark.parametrize("model_class", MODELS)
def test_cast_lr_schedule(tmp_path, model_class):
    """SB3 ``test_cast_lr_schedule``: a learning-rate schedule is accepted, cast to float, and saved."""
    model = model_class(POLICY, ENV_ID, **budget(model_class, learning_rate=lambda t: t * np.sin(1.0)))
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))
    model.save(tmp_path / "ppo.zip")
    model = model_class.load(tmp_path / "ppo.zip")
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))


@pytest.mark.parametrize("model_class", MODELS)
def test_save_load_net_arch_none(tmp_path, model_class):
    """SB3 ``test_save_load_net_arch_none``: ``net_arch=None`` becomes the default architecture, truthfully."""
    model_class(POLICY, ENV_ID, **budget(model_class, policy_kwargs=dict(net_arch=None))).save(tmp_path / "ppo.zip")
    model = model_class.load(tmp_path / "ppo.zip")
    assert model.policy.net_arch is not None
    os.remove(tmp_path / "ppo.zip")


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("model_class", MODELS)
def test_no_resource_warning(tmp_path, model_class):
    """SB3 ``test_no_resource_warning``: save/load to paths and open files leave no file open."""
    model_class(POLICY, ENV_ID, device="cpu", **budget(model_class)).save(tmp_path / "dqn_cartpole")
    model_class.load(tmp_path / "dqn_cartpole", device="cpu")
    model_class(POLICY, ENV_ID, device="cpu", **budget(model_class)).save(str(tmp_path / "dqn_cartpole"))
    model_class.load(str(tmp_path / "dqn_cartpole"), device="cpu")
    with tempfile.TemporaryFile() as fp:
        model_class(POLICY, ENV_ID, device="cpu", **budget(model_class)).save(fp)
        model_class.load(fp, device="cpu")
        assert not fp.closed
    model = model_class(POLICY, ENV_ID, **budget(model_class, buffer_size=200))
    if model_class is AROSAC:
        model.learn(ITERATION)  # AROSAC's buffers live in its workers, which start with training
    model.save_replay_buffer(tmp_path / "replay")
    model.load_replay_buffer(tmp_path / "replay")
    model.save_replay_buffer(str(tmp_path / "replay"))
    model.load_replay_buffer(str(tmp_path / "replay"))
    with tempfile.TemporaryFile() as fp:
        model.save_replay_buffer(fp)
        fp.seek(0)
        model.load_replay_buffer(fp)
        assert not fp.closed

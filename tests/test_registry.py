"""The env table (robust_options.envs.registry): one EnvInfo per id, read by registration, the CLI,
evaluation and the algorithms; episode caps through gymnasium.make; a user's own env."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import robust_options  # noqa: F401  (registers the envs)
from robust_options.algos.registry import get_algorithm
from robust_options.algos.rosac import PAPER_HYPERPARAMETERS
from robust_options.cli import SHORT_ENV_NAMES, main
from robust_options.envs import ENV_IDS, ENV_INFOS, EnvInfo, get_env_info, register_multitask_env
from robust_options.envs import registry as registry_module
from robust_options.eval import DEFAULT_TASK_LENGTHS, default_task_length
from robust_options.eval.rollouts import EnvPool
from rooms_controller import safe_action


def episode_length(env, task_length=40):
    """Steps of one episode of the always-successful Rooms controller on a long task (only a cap ends it)."""
    observation, _ = env.reset(seed=0, options={"max_subtasks": task_length})
    for steps in range(1, 10_000):
        observation, _, terminated, truncated, info = env.step(safe_action(observation))
        if terminated or truncated:
            return steps, truncated, info
    raise AssertionError("the episode did not end")


# ----------------------------------------------------------------------------- episode caps


def test_make_caps_episodes_at_the_registered_cap():
    env = gym.make("RobustRooms-v0")
    assert env.spec.max_episode_steps == 150 == env.unwrapped.max_episode_steps
    assert gym.spec("RobustRooms-v0").max_episode_steps == 150
    steps, truncated, info = episode_length(env)
    assert steps == 150 and truncated and info["is_success"] is False  # the env's own truncation, on a task
    assert not any(isinstance(w, gym.wrappers.TimeLimit) for w in _wrappers(env))  # one cap, the env's


@pytest.mark.parametrize("cap", [30, 400])
def test_make_max_episode_steps_sets_the_env_s_own_cap(cap):
    env = gym.make("RobustRooms-v0", max_episode_steps=cap)
    assert env.unwrapped.max_episode_steps == cap and env.spec.max_episode_steps == cap
    steps, truncated, _ = episode_length(env)
    assert steps == cap and truncated
    # The spec remakes the same env.
    again = gym.make(env.spec)
    assert again.unwrapped.max_episode_steps == cap and again.spec.max_episode_steps == cap


def test_make_minus_one_lifts_the_cap_and_none_means_the_registered_one():
    env = gym.make("RobustRooms-v0", max_episode_steps=-1)
    assert env.unwrapped.max_episode_steps is None and env.spec.max_episode_steps is None
    steps, truncated, info = episode_length(env, task_length=20)
    assert steps > 150 and not truncated and info["is_success"]
    assert gym.make(env.spec).unwrapped.max_episode_steps is None
    # None is make's default: it cannot be told from leaving the argument out.
    assert gym.make("RobustRooms-v0", max_episode_steps=None).unwrapped.max_episode_steps == 150


@pytest.mark.parametrize(("env_id", "cap"), [("RobustGridRooms-v0", 200), ("RobustF110-v0", 500)])
def test_every_registered_env_takes_its_cap_from_make(env_id, cap):
    assert gym.make(env_id).unwrapped.max_episode_steps == cap == gym.spec(env_id).max_episode_steps
    env = gym.make(env_id, max_episode_steps=7)
    assert env.unwrapped.max_episode_steps == 7 == env.spec.max_episode_steps


def test_evaluation_lifts_the_cap_and_the_spec_follows():
    pool = EnvPool.from_env("RobustRooms-v0", env_kwargs={"max_episode_steps": 30})
    env = pool.envs[0]
    assert env.unwrapped.max_episode_steps is None and env.spec.max_episode_steps is None
    kept = EnvPool.from_env("RobustRooms-v0", env_kwargs={"max_episode_steps": 30}, lift_episode_cap=False)
    assert kept.envs[0].unwrapped.max_episode_steps == 30
    instance = EnvPool.from_env(gym.make("RobustRooms-v0", max_episode_steps=30))
    steps, truncated, info = episode_length(instance.envs[0], task_length=20)
    assert steps > 150 and info["is_success"]


def test_cli_env_set_max_episode_steps_trains_with_it(tmp_path, monkeypatch):
    made = []
    make = gym.make

    def spy(*args, **kwargs):
        env = make(*args, **kwargs)
        made.append(env)
        return env

    monkeypatch.setattr(gym, "make", spy)
    out = tmp_path / "run"
    argv = ["train", "rooms", "--algo", "sac", "--steps", "60", "--out", str(out), "--env-set", "max_episode_steps=20"]
    argv += ["--set", "learning_starts=1000", "--eval-freq", "0", "--checkpoint-freq", "0", "--no-progress"]
    assert main(argv) == 0
    training_env = made[0]
    assert training_env.unwrapped.max_episode_steps == 20 and training_env.spec.max_episode_steps == 20
    assert training_env.unwrapped.episode_steps <= 20
    assert json.loads((out / "run.json").read_text())["env_kwargs"] == {"max_episode_steps": 20}


def test_cli_refuses_max_episode_steps_none(tmp_path, capsys):
    argv = ["train", "rooms", "--algo", "sac", "--steps", "10", "--out", str(tmp_path / "run")]
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--env-set", "max_episode_steps=None"])
    assert exit_.value.code == 2
    assert "max_episode_steps=-1 lifts it" in capsys.readouterr().err and not (tmp_path / "run").exists()


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


# ----------------------------------------------------------------------------- the table and its views


def test_the_views_read_the_table():
    for info in ENV_INFOS.values():
        assert ENV_IDS[info.id] == info.entry_point
        assert SHORT_ENV_NAMES[info.short_name] == info.id
        assert DEFAULT_TASK_LENGTHS[info.id] == info.evaluation_task_length == default_task_length(info.id)
        assert gym.spec(info.id).entry_point == info.entry_point
    assert dict(SHORT_ENV_NAMES) == {
        "rooms": "RobustRooms-v0",
        "two_doors": "RobustTwoDoorRooms-v0",
        "grid": "RobustGridRooms-v0",
        "f110": "RobustF110-v0",
        "f110_rooms": "RobustF110Rooms-v0",
        "f110_blocked": "RobustF110Blocked-v0",
        "f110_turn": "RobustF110Turn-v0",
        "f110_obstacle_testing": "RobustF110ObstacleTesting-v0",
        "ant_rooms": "RobustAntRooms-v0",
        "pick_place": "RobustPickPlace-v0",
    }
    assert default_task_length("RobustF110-v0") == 25 and default_task_length("Unknown-v0") == 5
    rooms = get_env_info("robust_options:RobustRooms-v0")
    assert PAPER_HYPERPARAMETERS["RobustRooms-v0"] == dict(rooms.hyperparameters["rosac"])
    assert "RobustGridRooms-v0" not in PAPER_HYPERPARAMETERS
    sac = get_algorithm("sac")
    assert sac.hyperparameters("RobustRooms-v0")["batch_size"] == 300
    assert sac.hyperparameters("RobustGridRooms-v0") == {"learning_starts": 1_000}
    assert get_algorithm("rosac").hyperparameters("RobustF110-v0")["policy_kwargs"] == {"net_arch": [128, 128]}


def test_settings_are_copies():
    settings = PAPER_HYPERPARAMETERS["RobustRooms-v0"]
    settings["net_arch"].append(7)
    assert PAPER_HYPERPARAMETERS["RobustRooms-v0"]["net_arch"] == [64, 64]
    with pytest.raises(TypeError):
        get_env_info("RobustRooms-v0").hyperparameters["rosac"]["learning_rate"] = 1.0  # read-only


@pytest.fixture
def user_env():
    """A user's own env registered through the table; removed again afterwards."""
    info = EnvInfo(
        id="MyGridRooms-v3",
        entry_point="robust_options.envs.finite:GridRoomsEnv",
        short_name="mygrid",
        evaluation_task_length=7,
        max_episode_steps=33,
        hyperparameters={"sac": {"learning_starts": 5}},
        kwargs={"slip": 0.0},
    )
    register_multitask_env(info)
    yield info
    registry_module._REGISTRY.pop(info.id)
    gym.registry.pop(info.id)


def test_a_user_env_registers_the_same_way(user_env):
    env = gym.make("MyGridRooms-v3")
    assert env.unwrapped.world.slip == 0.0 and env.unwrapped.max_episode_steps == 33 == env.spec.max_episode_steps
    assert SHORT_ENV_NAMES["mygrid"] == "MyGridRooms-v3" and DEFAULT_TASK_LENGTHS["MyGridRooms-v3"] == 7
    assert get_algorithm("sac").hyperparameters("MyGridRooms-v3") == {"learning_starts": 5}
    assert register_multitask_env(user_env) is user_env  # the same info again: nothing happens
    with pytest.raises(ValueError, match="already registered"):
        register_multitask_env(EnvInfo(id="MyGridRooms-v3", entry_point="robust_options.envs.rooms:RoomsEnv"))
    with pytest.raises(ValueError, match="short_name: 'mygrid' already names"):
        register_multitask_env(EnvInfo(id="Other-v0", entry_point="x:Y", short_name="mygrid"))
    with pytest.raises(ValueError, match="already registered"):
        register_multitask_env(EnvInfo(id="Pendulum-v1", entry_point="x:Y"))


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        (dict(id="no version", entry_point="a:B"), ValueError, "id must be a Gymnasium env id"),
        (dict(id="A-v0", entry_point="no_colon"), ValueError, "entry_point"),
        (dict(id="A-v0", entry_point=3), TypeError, "entry_point"),
        (dict(id="A-v0", entry_point="a:B", short_name="Rooms"), ValueError, "short_name"),
        (dict(id="A-v0", entry_point="a:B", evaluation_task_length=0), ValueError, "evaluation_task_length"),
        (dict(id="A-v0", entry_point="a:B", max_episode_steps=1.5), ValueError, "max_episode_steps"),
        (dict(id="A-v0", entry_point="a:B", hyperparameters={"sac": 3}), TypeError, r"hyperparameters\['sac'\]"),
        (dict(id="A-v0", entry_point="a:B", kwargs={"max_episode_steps": 9}), ValueError, "EnvInfo.max_episode_steps"),
    ],
)
def test_bad_env_infos_raise(kwargs, error, message):
    with pytest.raises(error, match=message):
        EnvInfo(**kwargs)
    with pytest.raises(TypeError, match="EnvInfo"):
        register_multitask_env({"id": "A-v0"})


def test_the_cap_wrapper_keeps_observations_and_rewards():
    plain = gym.make("RobustRooms-v0", max_episode_steps=-1)
    capped = gym.make("RobustRooms-v0", max_episode_steps=500)
    for env in (plain, capped):
        env.reset(seed=3)
    for _ in range(40):
        a, b = plain.step([0.3, 0.1]), capped.step([0.3, 0.1])
        np.testing.assert_array_equal(a[0]["observation"], b[0]["observation"])
        assert a[1:4] == b[1:4]
        if a[2] or a[3]:
            break


# ---------------------------------------------------------------------------------- names and algorithms
def test_one_resolver_turns_names_into_ids():
    assert registry_module.resolve_env_id("rooms") == "RobustRooms-v0"
    assert registry_module.resolve_env_id("ROOMS") == "RobustRooms-v0"
    assert registry_module.resolve_env_id("RobustF110-v0") == "RobustF110-v0"
    assert registry_module.resolve_env_id("CartPole-v1") == "CartPole-v1"  # any Gymnasium id
    with pytest.raises(ValueError, match=r"unknown environment 'moon'; use one of rooms, .*f110"):
        registry_module.resolve_env_id("moon")


def test_the_algorithm_registry_holds_classes_imported_on_first_use():
    from robust_options.algos import ROSAC

    rosac = get_algorithm("rosac")
    assert rosac.cls == "robust_options.algos.rosac.rosac:ROSAC" and rosac.algorithm_class() is ROSAC
    accepted = rosac.accepted_parameters()
    assert {"deterministic_rollouts", "adversary_epsilon", "learning_rate", "policy_kwargs"} <= accepted
    assert not {"self", "policy", "env", "seed", "verbose"} & accepted
    # The env's table first, then the constructor's default (SB3's target_update_interval=1).
    assert rosac.default_value("RobustRooms-v0", "learning_starts") == 10_000
    assert rosac.default_value("RobustRooms-v0", "target_update_interval") == 1
    assert rosac.default_value("RobustRooms-v0", "no_such_setting") is None


def test_an_algorithm_registers_by_class_name_alone():
    from robust_options.algos.registry import AlgorithmSpec

    spec = AlgorithmSpec(
        "sac_by_name", "SAC named by its import path", cls="stable_baselines3:SAC", policy="MultiInputPolicy"
    )
    model = spec.make(gym.make("RobustRooms-v0"), seed=0, learning_starts=5, buffer_size=100)
    assert type(model).__name__ == "SAC" and model.learning_starts == 5 and model.seed == 0
    assert "buffer_size" in spec.accepted_parameters()
    missing = AlgorithmSpec("missing", "a class whose package is not installed", cls="no_such_package.algos:Algo")
    assert missing.accepted_parameters() is None and missing.default_value(None, "gamma") is None
    with pytest.raises(ModuleNotFoundError):
        missing.make(gym.make("RobustRooms-v0"))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({}, "cls: algorithm 'x' needs a class"),
        ({"make": lambda env, **kw: None}, "cls: algorithm 'x' needs a class"),
        ({"cls": "stable_baselines3.SAC"}, "cls: 'stable_baselines3.SAC' is not 'module:Class'"),
    ],
)
def test_an_algorithm_without_a_class_or_both_functions_is_refused(kwargs, message):
    from robust_options.algos.registry import AlgorithmSpec

    with pytest.raises(ValueError, match=message):
        AlgorithmSpec("x", "refused", **kwargs)

"""One table of per-env facts: each multi-task env is one :class:`EnvInfo`, read by everything else.

An :class:`EnvInfo` holds what the library knows about one env id: its entry point, the CLI's
short name, the paper's evaluation task length, the evaluation budget (episodes per evaluation,
MCTS simulations), the per-episode step cap of training episodes, and the paper's hyperparameters
per algorithm family. Gymnasium registration, the CLI (``SHORT_ENV_NAMES``), evaluation
(``DEFAULT_TASK_LENGTHS``, ``default_evaluation_episodes``, ``default_mcts_simulations``) and the
algorithms' default tables (``PAPER_HYPERPARAMETERS``, the SAC baseline's) are views of this table,
so adding an env is one entry. A user's own env registers the same way::

    from robust_options.envs import EnvInfo, register_multitask_env

    register_multitask_env(EnvInfo(id="MyRooms-v0", entry_point="my_package.envs:MyRoomsEnv",
                                   short_name="myrooms", max_episode_steps=200))

**Episode caps.** ``gymnasium.make(id, max_episode_steps=N)`` does not pass ``N`` to the env: it
wraps the env in a ``TimeLimit``. A multi-task env keeps its own cap instead (its truncation
reports ``is_success=False`` on a task, and evaluation lifts it), so each registered spec carries
:class:`MultiTaskTimeLimit` as an additional wrapper: it hands the ``TimeLimit``'s cap to the env's
own ``max_episode_steps`` and takes the ``TimeLimit`` away, and its ``spec.max_episode_steps`` is
the env's cap. Hence ``make(id)`` caps at :attr:`EnvInfo.max_episode_steps`, ``make(id,
max_episode_steps=N)`` at ``N``, and ``make(id, max_episode_steps=-1)`` (Gymnasium's "no
``TimeLimit``") lifts the cap. ``max_episode_steps=None`` is ``make``'s default, so it means the
registered cap: ``make`` cannot tell it from leaving the argument out.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec, WrapperSpec
from gymnasium.utils import RecordConstructorArgs
from gymnasium.wrappers import TimeLimit

from robust_options._validation import positive_int
from robust_options.envs.core import get_multitask_env

__all__ = [
    "BUILTIN_ENVS",
    "ENV_INFOS",
    "SHORT_ENV_NAMES",
    "EnvInfo",
    "EnvTable",
    "MultiTaskTimeLimit",
    "get_env_info",
    "register_builtin_envs",
    "register_multitask_env",
    "resolve_env_id",
]

_ID_PATTERN = re.compile(r"^(?:[\w.-]+/)?[\w.:-]+-v\d+$")
_SHORT_NAME_PATTERN = re.compile(r"^[a-z][a-z0-9_]*$")


def _frozen(mapping: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{name} must be a mapping, got {type(mapping).__name__}")
    if not all(isinstance(key, str) for key in mapping):
        raise TypeError(f"{name} must have string keys")
    return MappingProxyType(copy.deepcopy(dict(mapping)))


@dataclass(frozen=True)
class EnvInfo:
    """What the library knows about one multi-task env id.

    Attributes:
        id: the Gymnasium id (``Name-vN``).
        entry_point: ``"module:Class"`` (or a callable) building the env, as for ``gymnasium.register``.
        short_name: the CLI's name for it (lower case, e.g. ``"rooms"``), or ``None``.
        evaluation_task_length: the number of subtasks an evaluation task has by default (the paper:
            5 for Rooms, 25 for F1/10th; Section 5, "Evaluation").
        evaluation_episodes: the episodes of an evaluation by default (random: in all; exhaustive:
            per task; MCTS: on the task it found). The paper's 100 (Section 5, "Evaluation");
            smaller where one episode is slow (the MuJoCo envs), so that the periodic evaluation
            during training stays affordable.
        mcts_simulations: the MCTS adversary's search budget by default, in simulations (one
            episode each). The paper's 1000 (keyshor/rosac, ``hybrid_gym/eval.py``); smaller on the
            MuJoCo envs, as ``evaluation_episodes``.
        max_episode_steps: the per-episode step cap of an env made by ``gymnasium.make(id)`` (the
            training cap; ``None``: no cap). It replaces the constructor's default.
        hyperparameters: algorithm family -> the paper's settings on this env. ``"rosac"`` (read by
            ROSAC, ROSAC_a, and AROSAC and its baselines): ``learning_rate``, ``ent_coef``,
            ``batch_size`` (per subtask), ``learning_starts``, ``net_arch``. ``"sac"`` (the SB3 SAC
            baseline): keyword arguments of ``stable_baselines3.SAC``.
        kwargs: constructor keyword arguments the registered spec passes (``max_episode_steps`` is
            not one of them: set the field above).
        description: one line for listings.
    """

    id: str
    entry_point: str | Callable[..., gym.Env]
    short_name: str | None = None
    evaluation_task_length: int = 5
    evaluation_episodes: int = 100
    mcts_simulations: int = 1000
    max_episode_steps: int | None = None
    hyperparameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not _ID_PATTERN.match(self.id):
            raise ValueError(f"id must be a Gymnasium env id such as 'MyEnv-v0', got {self.id!r}")
        if isinstance(self.entry_point, str):
            if ":" not in self.entry_point:
                raise ValueError(f"entry_point must be 'module:attribute' or a callable, got {self.entry_point!r}")
        elif not callable(self.entry_point):
            raise TypeError(f"entry_point must be 'module:attribute' or a callable, got {self.entry_point!r}")
        if self.short_name is not None and (
            not isinstance(self.short_name, str) or not _SHORT_NAME_PATTERN.match(self.short_name)
        ):
            raise ValueError(
                f"short_name must be a lower-case name such as 'rooms' (letters, digits, _), got {self.short_name!r}"
            )
        positive_int(self.evaluation_task_length, "evaluation_task_length")
        positive_int(self.evaluation_episodes, "evaluation_episodes")
        positive_int(self.mcts_simulations, "mcts_simulations")
        positive_int(self.max_episode_steps, "max_episode_steps", allow_none=True)
        families = _frozen(self.hyperparameters, "hyperparameters")
        frozen = {family: _frozen(values, f"hyperparameters[{family!r}]") for family, values in families.items()}
        object.__setattr__(self, "hyperparameters", MappingProxyType(frozen))
        kwargs = _frozen(self.kwargs, "kwargs")
        if "max_episode_steps" in kwargs:
            raise ValueError("kwargs: set the episode cap with EnvInfo.max_episode_steps, not in kwargs")
        object.__setattr__(self, "kwargs", kwargs)
        if not isinstance(self.description, str):
            raise TypeError(f"description must be a string, got {type(self.description).__name__}")

    def settings(self, family: str) -> dict[str, Any] | None:
        """A fresh copy of the settings for ``family`` (the paper's ``"rosac"``, ``"sac"``; the
        library's departures from them, ``"rosac_library"``), or ``None``."""
        values = self.hyperparameters.get(family)
        return None if values is None else copy.deepcopy(dict(values))


class MultiTaskTimeLimit(gym.Wrapper, RecordConstructorArgs):
    """Hands ``gymnasium.make``'s ``TimeLimit`` to the multi-task env's own per-episode cap.

    ``make`` builds ``TimeLimit(env, N)`` from its ``max_episode_steps`` argument (or the spec's);
    this wrapper, applied right after it, sets ``env.unwrapped.max_episode_steps = N``, drops the
    ``TimeLimit`` (one cap, the env's, which evaluation can lift), and reports the env's live cap
    as ``spec.max_episode_steps``. With no ``TimeLimit`` below (``max_episode_steps=-1``, or a
    spec without a cap), the env has no per-episode cap.
    """

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        cap = None
        if isinstance(env, TimeLimit):
            cap = positive_int(env._max_episode_steps, "max_episode_steps")
            env = env.env
        gym.Wrapper.__init__(self, env)
        get_multitask_env(env).max_episode_steps = cap

    @property
    def spec(self) -> EnvSpec | None:  # type: ignore[override]  # gymnasium's Wrapper.spec is a property too
        """The env's spec, with ``max_episode_steps`` the env's own cap now."""
        spec = super().spec
        if spec is None:
            return None
        return dataclasses.replace(spec, max_episode_steps=get_multitask_env(self.env).max_episode_steps)


_TIME_LIMIT_WRAPPER = WrapperSpec(name="MultiTaskTimeLimit", entry_point=f"{__name__}:MultiTaskTimeLimit", kwargs={})

# --------------------------------------------------------------------------------------------
# The table.
# --------------------------------------------------------------------------------------------

_REGISTRY: dict[str, EnvInfo] = {}


class EnvTable(Mapping[str, Any]):
    """A read-only, live view of the registry: ``key(info) -> value(info)`` for every info that has one.

    ``key`` or ``value`` returning ``None`` leaves the entry out. The view follows later
    registrations, so tables made from it (``SHORT_ENV_NAMES``, ``PAPER_HYPERPARAMETERS``...) know
    a user's own envs too.
    """

    def __init__(
        self,
        value: Callable[[EnvInfo], Any],
        key: Callable[[EnvInfo], str | None] = lambda info: info.id,
        extra: Mapping[str, Any] | None = None,
    ) -> None:
        self._key = key
        self._value = value
        self._extra = MappingProxyType(dict(extra or {}))

    def _items(self) -> dict[str, Any]:
        items: dict[str, Any] = {}
        for info in _REGISTRY.values():
            key, value = self._key(info), self._value(info)
            if key is not None and value is not None:
                items[key] = value
        return {**items, **self._extra}

    def __getitem__(self, key: str) -> Any:
        return self._items()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())

    def __repr__(self) -> str:
        return f"EnvTable({self._items()!r})"


ENV_INFOS: Mapping[str, EnvInfo] = EnvTable(lambda info: info)
#: Short name (the CLI's ``rooms``, ``f110``...) -> env id, for every env registered with one.
SHORT_ENV_NAMES: Mapping[str, str] = EnvTable(lambda info: info.id, key=lambda info: info.short_name)


def get_env_info(env_id: str | None) -> EnvInfo | None:
    """The :class:`EnvInfo` of ``env_id`` (``"module:Id"`` accepted), or ``None`` if it is not registered here."""
    if not env_id:
        return None
    return _REGISTRY.get(str(env_id).split(":")[-1])


def resolve_env_id(name: str) -> str:
    """A short name (``rooms``, ``f110``...) or a Gymnasium id registered anywhere -> the id.

    The one place an env's name becomes its id (the CLI, run configs and experiment specs all ask
    here); ``ValueError`` naming the short names if ``name`` is neither.
    """
    env_id = SHORT_ENV_NAMES.get(str(name).lower(), str(name))
    if env_id not in gym.registry:
        raise ValueError(
            f"unknown environment {name!r}; use one of {', '.join(SHORT_ENV_NAMES)} or a registered id "
            f"such as {', '.join(SHORT_ENV_NAMES.values())}"
        )
    return env_id


def register_multitask_env(info: EnvInfo, *, replace: bool = False) -> EnvInfo:
    """Add ``info`` to the table and register its id with Gymnasium; return it.

    Registering the same info again does nothing. Another info under a registered id or short name
    raises ``ValueError`` unless ``replace=True`` (an id another library registered with Gymnasium
    counts too).
    """
    if not isinstance(info, EnvInfo):
        raise TypeError(f"info must be an EnvInfo, got {type(info).__name__}")
    known = _REGISTRY.get(info.id)
    if known == info and info.id in gym.registry:
        return info
    if not replace:
        if known is not None or info.id in gym.registry:
            raise ValueError(f"id: {info.id!r} is already registered; pass replace=True to replace it")
        for other in _REGISTRY.values():
            if info.short_name is not None and other.short_name == info.short_name:
                raise ValueError(f"short_name: {info.short_name!r} already names {other.id!r}")
    else:
        for other_id, other in list(_REGISTRY.items()):
            if other_id != info.id and info.short_name is not None and other.short_name == info.short_name:
                raise ValueError(f"short_name: {info.short_name!r} already names {other.id!r}")
    _REGISTRY[info.id] = info
    gym.register(
        id=info.id,
        entry_point=info.entry_point,
        max_episode_steps=info.max_episode_steps,
        disable_env_checker=False,
        kwargs=dict(info.kwargs),
        additional_wrappers=(_TIME_LIMIT_WRAPPER,),
    )
    return info


# --------------------------------------------------------------------------------------------
# The library's envs. Settings: the paper (Section 5 and Appendix "Experimental Details") and the
# authors' repository keyshor/rosac (test/rooms/masac.py, test/f110_turn/masac.py for ROSAC).
# --------------------------------------------------------------------------------------------

# Rooms' settings, shared by the two-door room (the authors' scripts give both the same SAC settings:
# keyshor/rosac, test/rooms/masac.py and test/rooms/cegrl_two_doors.py).
_ROOMS_HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    # batch_size per subtask: 3 x 100, the paper's 300 in total.
    "rosac": dict(learning_rate=1e-2, ent_coef=0.05, batch_size=100, learning_starts=10_000, net_arch=[64, 64]),
    # ROSAC's library defaults where they depart from the paper's: the stability study's best
    # configuration on Rooms (docs/rosac.md, Stability; not studied on the two-door room). The
    # policy's options go to MultiTaskPolicy.
    "rosac_library": dict(
        subtask_timeouts="pessimistic",
        batch_size=256,
        learning_rate={"schedule": "linear", "start": 1e-2, "end": 1e-3, "end_fraction": 0.5},
        critic_layer_norm=True,
        target_actor=True,
        deterministic_target_actor=True,
    ),
    # Plain SAC with ROSAC's settings and total batch (3 subtasks x 100).
    "sac": dict(
        learning_rate=1e-2,
        ent_coef=0.05,
        batch_size=300,
        learning_starts=10_000,
        tau=0.005,
        gamma=0.99,
        policy_kwargs=dict(net_arch=[64, 64]),
    ),
}

BUILTIN_ENVS: tuple[EnvInfo, ...] = (
    EnvInfo(
        id="RobustRooms-v0",
        entry_point="robust_options.envs.rooms:RoomsEnv",
        short_name="rooms",
        evaluation_task_length=5,
        max_episode_steps=150,
        hyperparameters=_ROOMS_HYPERPARAMETERS,
        description="point robot in a room with three exits (paper, Section 5)",
    ),
    EnvInfo(
        id="RobustTwoDoorRooms-v0",
        entry_point="robust_options.envs.rooms_two_doors:TwoDoorRoomsEnv",
        short_name="two_doors",
        evaluation_task_length=5,
        max_episode_steps=150,
        hyperparameters=_ROOMS_HYPERPARAMETERS,
        description="Rooms with two top doors, one a trap (the authors' unpublished rooms_two_doors)",
    ),
    EnvInfo(
        id="RobustGridRooms-v0",
        entry_point="robust_options.envs.finite:GridRoomsEnv",
        short_name="grid",
        evaluation_task_length=5,
        max_episode_steps=200,
        description="Rooms on a grid of cells, a finite multi-task MDP for the exact solvers",
    ),
    EnvInfo(
        id="RobustF110-v0",
        entry_point="robust_options.envs.f110:F110Env",
        short_name="f110",
        evaluation_task_length=25,
        max_episode_steps=500,
        hyperparameters={
            # batch_size per subtask: the paper's 5 x 128.
            "rosac": dict(
                learning_rate=1e-3, ent_coef=0.06, batch_size=128, learning_starts=10_000, net_arch=[128, 128]
            ),
            "sac": dict(
                learning_rate=1e-3,
                ent_coef=0.06,
                batch_size=640,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.99,
                policy_kwargs=dict(net_arch=[128, 128]),
            ),
        },
        description="F1/10th car with a LiDAR over five track segments (paper, Sections 1 and 5)",
    ),
    EnvInfo(
        id="RobustF110Rooms-v0",
        entry_point="robust_options.envs.f110.rooms:F110RoomsEnv",
        short_name="f110_rooms",
        # F1/10th's (the paper's); the authors' test/f110_rooms/eval.py drives until 100 jumps.
        evaluation_task_length=25,
        max_episode_steps=500,  # F1/10th's training cap (the authors' 50 steps per subtask are the env's default)
        # The authors train f110_rooms with TD3 only (test/f110_rooms/cegrl.py, train.py: lr 3e-4,
        # batch 100, buffer 50,000, (200, 50) networks, action noise 4.0), never with ROSAC or SAC:
        # these are F1/10th's settings (test/f110_turn/masac.py), the SAC baseline's batch 3 x 128.
        hyperparameters={
            "rosac": dict(
                learning_rate=1e-3, ent_coef=0.06, batch_size=128, learning_starts=10_000, net_arch=[128, 128]
            ),
            "sac": dict(
                learning_rate=1e-3,
                ent_coef=0.06,
                batch_size=384,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.99,
                policy_kwargs=dict(net_arch=[128, 128]),
            ),
        },
        description="F1/10th car through a room, past a random obstacle, into a hall (the authors' f110_rooms)",
    ),
    EnvInfo(
        id="RobustF110Blocked-v0",
        entry_point="robust_options.envs.f110.blocked:F110BlockedEnv",
        short_name="f110_blocked",
        # F1/10th's (the paper's); the authors' test/f110_blocked/eval.py drives until 100 jumps. One
        # subtask: a task is it repeated, so the exhaustive adversary has one task of each length.
        evaluation_task_length=25,
        max_episode_steps=500,  # F1/10th's training cap (the authors' 50 steps per subtask are the env's default)
        # The authors train f110_blocked with TD3 only (test/f110_blocked/cegrl.py, train.py: lr 3e-4,
        # batch 100, buffer 50,000, (200, 50) networks, action noise 4.0), never with ROSAC or SAC:
        # these are F1/10th's settings (test/f110_turn/masac.py), the SAC baseline's batch 1 x 128.
        hyperparameters={
            "rosac": dict(
                learning_rate=1e-3, ent_coef=0.06, batch_size=128, learning_starts=10_000, net_arch=[128, 128]
            ),
            "sac": dict(
                learning_rate=1e-3,
                ent_coef=0.06,
                batch_size=128,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.99,
                policy_kwargs=dict(net_arch=[128, 128]),
            ),
        },
        description="F1/10th car up a wide hall past a block every 15 m, one subtask (the authors' f110_blocked)",
    ),
    EnvInfo(
        id="RobustF110Turn-v0",
        entry_point="robust_options.envs.f110.turn:F110TurnEnv",
        short_name="f110_turn",
        evaluation_task_length=25,  # the authors' test/f110_turn/masac.py: MAX_JUMPS = 25
        max_episode_steps=500,  # masac.py's 500 steps per episode
        # This env's own scripts give F1/10th's settings (test/f110_turn/masac.py: lr 1e-3, alpha 0.06,
        # batch 128 per subtask, (128, 128) networks), as RobustF110-v0's entry; the SAC baseline's batch 5 x 128.
        hyperparameters={
            "rosac": dict(
                learning_rate=1e-3, ent_coef=0.06, batch_size=128, learning_starts=10_000, net_arch=[128, 128]
            ),
            "sac": dict(
                learning_rate=1e-3,
                ent_coef=0.06,
                batch_size=640,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.99,
                policy_kwargs=dict(net_arch=[128, 128]),
            ),
        },
        description="F1/10th car over a straight, square and sharp turns as obstacle modes (the authors' f110_turn)",
    ),
    EnvInfo(
        id="RobustF110ObstacleTesting-v0",
        entry_point="robust_options.envs.f110.obstacle_testing:F110ObstacleTestingEnv",
        short_name="f110_obstacle_testing",
        # F1/10th's (the paper's); the authors' test/f110_obstacle_testing/eval.py drives until 100 jumps.
        evaluation_task_length=25,
        max_episode_steps=500,  # F1/10th's training cap (train.py's 100 steps per mode are the env's default)
        # The authors train f110_obstacle_testing with TD3 only (test/f110_obstacle_testing/train.py:
        # stable-baselines 2, batch 512, (200, 50) networks, action noise 4.0), never with ROSAC or SAC:
        # these are F1/10th's settings (test/f110_turn/masac.py), the SAC baseline's batch 6 x 128.
        hyperparameters={
            "rosac": dict(
                learning_rate=1e-3, ent_coef=0.06, batch_size=128, learning_starts=10_000, net_arch=[128, 128]
            ),
            "sac": dict(
                learning_rate=1e-3,
                ent_coef=0.06,
                batch_size=768,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.99,
                policy_kwargs=dict(net_arch=[128, 128]),
            ),
        },
        description="F1/10th car over a straight, turns, a hall with an obstacle (the authors' f110_obstacle_testing)",
    ),
    EnvInfo(
        id="RobustAntRooms-v0",
        # Needs the mujoco extra; the string entry point keeps `import robust_options` free of mujoco.
        entry_point="robust_options.envs.ant_rooms:AntRoomsEnv",
        short_name="ant_rooms",
        evaluation_task_length=5,  # the authors' test/ant_rooms/masac.py and cegrl.py: MAX_JUMPS = 5
        # Its evaluation budget is smaller than the paper's 100 episodes and 1,000 simulations, which
        # would cost up to about 16 minutes of a core per periodic evaluation: about a minute here.
        # benchmarks/bench_eval_budget.py (results/eval_budget/), CPU seconds of one process on one
        # torch thread, an untrained ROSAC with the (256, 256) networks below, a 2-core AMD EPYC shared
        # with two training runs (repeats varied by up to 1.7x with the load): an untrained episode
        # 0.17 s (500 steps: its first subtask times out); an episode as long as a task can be
        # (5 x 500 steps) 0.70-0.96 s in a batch, 1.1-1.4 s alone; an MCTS simulation 0.16 s per
        # 500 steps, 16 at a time. One periodic evaluation at this budget (random, then MCTS 16 at a
        # time): 7.7 s with the untrained policy, 38-63 s with every episode as long as a task can be.
        evaluation_episodes=20,
        mcts_simulations=20,
        max_episode_steps=3000,  # masac.py's episode length (its 500 steps per subtask are the env's default)
        # The authors' SAC settings for Ant-Rooms (test/ant_rooms/masac.py, cegrl.py: hidden (256, 256),
        # lr 3e-4, alpha 0.1, batch 256, start_steps 10,000, gamma 0.99, polyak 0.995); the SAC
        # baseline's batch 3 x 256.
        hyperparameters={
            "rosac": dict(
                learning_rate=3e-4, ent_coef=0.1, batch_size=256, learning_starts=10_000, net_arch=[256, 256]
            ),
            "sac": dict(
                learning_rate=3e-4,
                ent_coef=0.1,
                batch_size=768,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.99,
                policy_kwargs=dict(net_arch=[256, 256]),
            ),
        },
        description="MuJoCo Ant through rooms and doors, needs the mujoco extra (the authors' ant_rooms)",
    ),
    EnvInfo(
        id="RobustPickPlace-v0",
        entry_point="robust_options.envs.pick_place:PickPlaceEnv",
        short_name="pick_place",
        evaluation_task_length=20,  # the authors' test/pick_place/cegrl.py: MAX_JUMPS = 20
        # Its evaluation budget is smaller than the paper's (up to about half an hour of a core per
        # periodic evaluation at 100 episodes and 1,000 simulations), as for Ant-Rooms: about a minute.
        # Measured the same way (benchmarks/bench_eval_budget.py), with the (1024, 1024, 1024)
        # networks below: an untrained episode 0.06 s in a batch (20 steps: its first subtask times
        # out); an episode as long as a task can be (20 x 20 steps) 0.97-1.7 s in a batch, 4.4-4.9 s
        # alone (the networks on one row); an MCTS simulation 0.08 s per 20 steps 16 at a time, 0.26 s
        # alone. One periodic evaluation at this budget (random, then MCTS 16 at a time): 2.7 s with
        # the untrained policy, 50-54 s with every episode as long as a task can be (76 s with 20
        # simulations). Sequential MCTS (mcts_parallel=1, a spec's default) searches 3-4 times slower.
        evaluation_episodes=10,
        mcts_simulations=16,
        max_episode_steps=400,  # 20 subtasks of 20 steps (cegrl.py's max_ep_len)
        # The authors train pick_place per mode with SAC only (test/pick_place/cegrl.py: lr 1e-3,
        # alpha 0.1, batch 256, gamma 0.95, 10,000 start steps, (1024, 1024, 1024) networks), never
        # with ROSAC: these are those settings, the SAC baseline's batch 21 x 256.
        hyperparameters={
            "rosac": dict(
                learning_rate=1e-3,
                ent_coef=0.1,
                batch_size=256,
                learning_starts=10_000,
                net_arch=[1024, 1024, 1024],
            ),
            "sac": dict(
                learning_rate=1e-3,
                ent_coef=0.1,
                batch_size=5376,
                learning_starts=10_000,
                tau=0.005,
                gamma=0.95,
                policy_kwargs=dict(net_arch=[1024, 1024, 1024]),
            ),
        },
        description="Fetch arm stacking three cubes: move, pick, place modes (the authors' pick_place; needs [mujoco])",
    ),
)


def register_builtin_envs() -> None:
    """Register the library's envs (idempotent)."""
    for info in BUILTIN_ENVS:
        register_multitask_env(info)

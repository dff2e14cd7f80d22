"""Multi-task environments obeying the contract of :mod:`robust_options.envs.core`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from robust_options._lazy import lazy_exports
from robust_options.envs.core import (
    Adversary,
    AdversaryContext,
    ExternalAdversary,
    FixedTaskAdversary,
    MultiTaskEnv,
    RandomAdversary,
    SubtaskFunctions,
    get_multitask_env,
    parse_task,
)
from robust_options.envs.env_checker import check_multitask_env
from robust_options.envs.game import StagewiseGame
from robust_options.envs.registry import (
    ENV_INFOS,
    EnvInfo,
    EnvTable,
    MultiTaskTimeLimit,
    get_env_info,
    register_builtin_envs,
    register_multitask_env,
)
from robust_options.envs.rooms import RoomsEnv

# Imported on first use: the F1/10th and finite modules compile numba kernels or need scipy, the MuJoCo envs mujoco.
_LAZY_EXPORTS = {
    "AntRoomsEnv": "ant_rooms",  # needs the mujoco extra
    "F110BlockedEnv": "f110",
    "F110Env": "f110",
    "F110ObstacleTestingEnv": "f110",
    "F110RoomsEnv": "f110",
    "F110TurnEnv": "f110",
    "FiniteMultiTaskEnv": "finite",
    "FiniteMultiTaskMDP": "finite",
    "GridRoomsEnv": "finite",
    "build_grid_rooms": "finite",
    "random_finite_mdp": "finite",
    "OptionsView": "game",
    "PickPlaceEnv": "pick_place",  # needs the mujoco extra
    "SubtaskMDP": "wrappers",
    "TransformMultiTaskObservation": "wrappers",
}

__all__ = [
    "ENV_IDS",
    "ENV_INFOS",
    *_LAZY_EXPORTS,
    "Adversary",
    "AdversaryContext",
    "EnvInfo",
    "EnvTable",
    "ExternalAdversary",
    "FixedTaskAdversary",
    "MultiTaskEnv",
    "MultiTaskTimeLimit",
    "RandomAdversary",
    "RoomsEnv",
    "StagewiseGame",
    "SubtaskFunctions",
    "check_multitask_env",
    "get_env_info",
    "get_multitask_env",
    "parse_task",
    "register_envs",
    "register_multitask_env",
]

# Env id -> entry point, a live view of the env table (robust_options.envs.registry).
ENV_IDS: Mapping[str, Any] = EnvTable(lambda info: info.entry_point)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY_EXPORTS)


def register_envs() -> None:
    """Register every robust-options env with Gymnasium (idempotent); see :func:`register_multitask_env`."""
    register_builtin_envs()

"""Multi-task environments obeying the contract of :mod:`robust_options.envs.core`."""

from __future__ import annotations

import gymnasium as gym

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
from robust_options.envs.game import StagewiseGame
from robust_options.envs.rooms import RoomsEnv

# Imported on first use: the F1/10th and finite modules compile numba kernels or need scipy.
_LAZY_EXPORTS = {
    "F110Env": "f110",
    "FiniteMultiTaskEnv": "finite",
    "FiniteMultiTaskMDP": "finite",
    "GridRoomsEnv": "finite",
    "build_grid_rooms": "finite",
    "random_finite_mdp": "finite",
    "OptionsView": "game",
    "SubtaskMDP": "wrappers",
}

__all__ = [
    "ENV_IDS",
    *_LAZY_EXPORTS,
    "Adversary",
    "AdversaryContext",
    "ExternalAdversary",
    "FixedTaskAdversary",
    "MultiTaskEnv",
    "RandomAdversary",
    "RoomsEnv",
    "StagewiseGame",
    "SubtaskFunctions",
    "get_multitask_env",
    "parse_task",
    "register_envs",
]

# Env id -> entry point. Time limits live inside the envs (per subtask and per episode), so no
# gymnasium TimeLimit is added: evaluation of long tasks lifts the episode cap with a kwarg.
ENV_IDS: dict[str, str] = {
    "RobustRooms-v0": "robust_options.envs.rooms:RoomsEnv",
    "RobustGridRooms-v0": "robust_options.envs.finite:GridRoomsEnv",
    "RobustF110-v0": "robust_options.envs.f110:F110Env",
}


__getattr__, __dir__ = lazy_exports(__name__, _LAZY_EXPORTS)


def register_envs() -> None:
    """Register every robust-options env with Gymnasium (idempotent)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, disable_env_checker=False)

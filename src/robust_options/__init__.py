"""robust-options: robust subtask policies (options) that compose under any adversarial task.

Importing the package registers its Gymnasium environments (``RobustRooms-v0`` and friends), so
``gymnasium.make("RobustRooms-v0")`` works after ``import robust_options``, and
``gymnasium.make("robust_options:RobustRooms-v0")`` works without it.
"""

from robust_options.envs import register_envs as _register_envs

__version__ = "0.1.0"

_register_envs()

__all__ = ["__version__"]

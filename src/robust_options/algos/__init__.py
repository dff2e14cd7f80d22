"""Learning algorithms for robust options, and the registry the CLI and benchmarks use.

``set_fast_path(False)`` sends training down its plain path of public torch and SB3 calls
(``fast_path_enabled()`` says which is on; :mod:`robust_options.algos.common._fast`).

Names are imported on first use, so that ``robust_options.algos.tabular`` (numpy and scipy only)
loads without torch and Stable-Baselines3, e.g. in its worker processes.
"""

from __future__ import annotations

from robust_options._lazy import lazy_exports

_EXPORTS = {
    "ALGORITHMS": "registry",
    "AlgorithmSpec": "registry",
    "get_algorithm": "registry",
    "register_algorithm": "registry",
    "MultiTaskBatch": "rosac.buffers",
    "MultiTaskReplayBuffer": "rosac.buffers",
    "MultiTaskPolicy": "rosac.policies",
    "default_threads": "common.device",
    "fast_path_enabled": "common._fast",
    "set_fast_path": "common._fast",
    "DEFAULT_HYPERPARAMETERS": "rosac.rosac",
    "PAPER_HYPERPARAMETERS": "rosac.rosac",
    "ROSAC": "rosac.rosac",
    "ROSAC_a": "rosac.rosac",
    "EpsilonGreedyAdversary": "rosac.rosac",
    "PolicySnapshot": "rosac.rosac",
    "AROSAC": "arosac.arosac",
    "DAGGER": "arosac.arosac",
    "NAIVE": "arosac.arosac",
    "MADDPG": "baselines.maddpg",
    "PAIRED": "baselines.paired",
    "TabularResult": "tabular",
    "async_value_iteration": "tabular",
    "bellman_operator": "tabular",
    "evaluate_options": "tabular",
    "extend_values": "tabular",
    "robust_q_learning": "tabular",
    "value_iteration": "tabular",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

"""Learning algorithms for robust options, and the registry the CLI and benchmarks use.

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
    "MultiTaskBatch": "buffers",
    "MultiTaskReplayBuffer": "buffers",
    "MultiTaskPolicy": "policies",
    "default_threads": "policies",
    "DEFAULT_HYPERPARAMETERS": "rosac",
    "PAPER_HYPERPARAMETERS": "rosac",
    "ROSAC": "rosac",
    "ROSAC_a": "rosac",
    "EpsilonGreedyAdversary": "rosac",
    "PolicySnapshot": "rosac",
    "AROSAC": "arosac",
    "DAGGER": "arosac",
    "NAIVE": "arosac",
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

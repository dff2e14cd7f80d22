"""Learning algorithms for robust options, and the registry the CLI and benchmarks use."""

from robust_options.algos.buffers import MultiTaskBatch, MultiTaskReplayBuffer
from robust_options.algos.policies import MultiTaskPolicy
from robust_options.algos.registry import ALGORITHMS, AlgorithmSpec, get_algorithm, register_algorithm
from robust_options.algos.rosac import PAPER_HYPERPARAMETERS, ROSAC, EpsilonGreedyAdversary, ROSAC_a

__all__ = [
    "ALGORITHMS",
    "PAPER_HYPERPARAMETERS",
    "ROSAC",
    "AlgorithmSpec",
    "EpsilonGreedyAdversary",
    "MultiTaskBatch",
    "MultiTaskPolicy",
    "MultiTaskReplayBuffer",
    "ROSAC_a",
    "get_algorithm",
    "register_algorithm",
]

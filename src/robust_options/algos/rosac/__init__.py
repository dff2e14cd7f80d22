"""ROSAC (paper, Algorithm 2) and ROSAC_a: the algorithm, its multi-task policy and its replay buffer."""

from robust_options.algos.rosac.buffers import MultiTaskBatch, MultiTaskReplayBuffer
from robust_options.algos.rosac.policies import MultiTaskActor, MultiTaskCritic, MultiTaskPolicy
from robust_options.algos.rosac.rosac import (
    DEFAULT_HYPERPARAMETERS,
    PAPER_HYPERPARAMETERS,
    ROSAC,
    EpsilonGreedyAdversary,
    PolicySnapshot,
    ROSAC_a,
)

__all__ = [
    "DEFAULT_HYPERPARAMETERS",
    "PAPER_HYPERPARAMETERS",
    "ROSAC",
    "EpsilonGreedyAdversary",
    "MultiTaskActor",
    "MultiTaskBatch",
    "MultiTaskCritic",
    "MultiTaskPolicy",
    "MultiTaskReplayBuffer",
    "PolicySnapshot",
    "ROSAC_a",
]

"""AROSAC (paper, Algorithm 3) and the baselines trained the same way, DAGGER and NAIVE: one SAC per
subtask, trained in parallel against a value-iteration adversary, and the backends that run them."""

from robust_options.algos.arosac.arosac import AROSAC, DAGGER, NAIVE

__all__ = ["AROSAC", "DAGGER", "NAIVE"]

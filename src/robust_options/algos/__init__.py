"""Learning algorithms for robust options, and the registry the CLI and benchmarks use."""

from robust_options.algos.registry import ALGORITHMS, AlgorithmSpec, get_algorithm, register_algorithm

__all__ = ["ALGORITHMS", "AlgorithmSpec", "get_algorithm", "register_algorithm"]

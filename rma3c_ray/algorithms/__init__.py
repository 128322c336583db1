"""RMA3C and its baselines as Ray RLlib (new API stack) algorithms; see ``registry.ALGORITHMS``."""

from rma3c_ray.algorithms.registry import ALGORITHMS, AlgoSpec, get_algorithm

__all__ = ["ALGORITHMS", "AlgoSpec", "get_algorithm"]

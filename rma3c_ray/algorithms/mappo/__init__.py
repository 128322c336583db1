"""MAPPO (Yu et al. 2022): shared actor, learner-only centralized value on the true joint observation."""

from rma3c_ray.algorithms.mappo.config import MAPPOConfig
from rma3c_ray.algorithms.mappo.mappo import MAPPO

__all__ = ["MAPPO", "MAPPOConfig"]

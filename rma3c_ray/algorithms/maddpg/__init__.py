"""MADDPG: centralized critics, one actor step per update (Lowe et al. 2017)."""

from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.maddpg.maddpg import MADDPG

__all__ = ["MADDPG", "MADDPGConfig"]

"""RMA3C (the paper's Algorithm 1): MADDPG's centralized critics plus one state adversary per agent,
trained by gradient descent-ascent."""

from rma3c_ray.algorithms.rma3c.config import RMA3CConfig
from rma3c_ray.algorithms.rma3c.rma3c import RMA3C

__all__ = ["RMA3C", "RMA3CConfig"]

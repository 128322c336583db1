"""RMA3C algorithm: MADDPG's training_step; its module carries the adversaries, so the env runners perturb
every agent's observation with chi_i in the loop, and each checkpoint's policy.pt holds chi* for baselines
trained or tested w/ chi*."""

from __future__ import annotations

from rma3c_ray.algorithms.maddpg.maddpg import MADDPG
from rma3c_ray.algorithms.rma3c.config import RMA3CConfig


class RMA3C(MADDPG):
    config_class = RMA3CConfig

"""M3DDPG (Li et al. 2019): MADDPG with a linearised worst-case shift of the other agents' actions."""

from rma3c_ray.algorithms.m3ddpg.m3ddpg import M3DDPG, M3DDPGConfig

__all__ = ["M3DDPG", "M3DDPGConfig"]

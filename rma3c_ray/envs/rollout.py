"""Uniformly random policy rollouts: the reference return every learning test and report compares with."""

from __future__ import annotations

import numpy as np

from rma3c_ray.envs import make_env
from rma3c_ray.errors import UserError


def random_action(space, rng: np.random.Generator):
    """A uniformly random action: a point of the simplex (Dirichlet(1)) for soft actions, an index otherwise."""
    if hasattr(space, "n"):
        return int(rng.integers(space.n))
    return rng.dirichlet(np.ones(space.shape[0])).astype(np.float32)


def random_returns(task: str, episodes: int = 100, seed: int = 0, **env_options) -> np.ndarray:
    """Episode returns (sum over agents and steps, the openai/maddpg convention) of a random policy."""
    if not isinstance(episodes, int) or episodes < 1:
        raise UserError(f"episodes must be a positive integer, got {episodes!r}")
    env = make_env(task, **env_options)
    rng = np.random.default_rng(seed)
    out = np.empty(episodes)
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        total = 0.0
        while env.agents:
            acts = {a: random_action(env.action_space(a), rng) for a in env.agents}
            _, rew, _, _, _ = env.step(acts)
            total += sum(rew.values())
        out[ep] = total
    return out

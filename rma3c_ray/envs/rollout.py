"""Reference rollouts: a uniformly random policy (the return every learning test and report compares with) and a
team that stands still."""

from __future__ import annotations

import numpy as np

from rma3c_ray.envs import make_env
from rma3c_ray.errors import UserError


def random_action(space, rng: np.random.Generator):
    """A uniformly random action: a point of the simplex (Dirichlet(1)) for soft actions, an index otherwise."""
    if hasattr(space, "n"):
        return int(rng.integers(space.n))
    return rng.dirichlet(np.ones(space.shape[0])).astype(np.float32)


def idle_action(space):
    """Standing still: action 0 (mpe2's no_action), or for soft actions the simplex point all on it (no force)."""
    if hasattr(space, "n"):
        return 0
    a = np.zeros(space.shape[0], dtype=np.float32)
    a[0] = 1.0
    return a


def _episode_returns(task: str, episodes: int, seed: int, act, **env_options) -> np.ndarray:
    if not isinstance(episodes, int) or episodes < 1:
        raise UserError(f"episodes must be a positive integer, got {episodes!r}")
    env = make_env(task, **env_options)
    rng = np.random.default_rng(seed)
    out = np.empty(episodes)
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        total = 0.0
        while env.agents:
            acts = {a: act(env.action_space(a), rng) for a in env.agents}
            _, rew, _, _, _ = env.step(acts)
            total += sum(rew.values())
        out[ep] = total
    return out


def random_returns(task: str, episodes: int = 100, seed: int = 0, **env_options) -> np.ndarray:
    """Episode returns (sum over agents and steps, the openai/maddpg convention) of a random policy."""
    return _episode_returns(task, episodes, seed, random_action, **env_options)


def idle_returns(task: str, episodes: int = 100, seed: int = 0, **env_options) -> np.ndarray:
    """Episode returns of a team that stands still (``idle_action`` every step). It reads nothing, so no
    perturbation of its observations changes it: a policy that stops when its input is perturbed gets this under
    any attack, which is how a policy can look robust while doing little (README, the robust variant)."""
    return _episode_returns(task, episodes, seed, lambda space, rng: idle_action(space), **env_options)


def random_team_observations(task: str, episodes: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Every state's observation per agent (agent -> (states, obs_dim)) over ``episodes`` episodes of a uniformly
    random team: the reference distribution of ``envs.threat`` (d_units std) and of its layout tests."""
    env = make_env(task)
    rng = np.random.default_rng(seed)
    seen: dict[str, list[np.ndarray]] = {a: [] for a in env.possible_agents}
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        while env.agents:
            for a in env.agents:
                seen[a].append(obs[a])
            obs, *_ = env.step({a: random_action(env.action_space(a), rng) for a in env.agents})
    return {a: np.asarray(v, np.float64) for a, v in seen.items()}

"""RLlib adapter: a task (perturbed or not) as an RLlib ``MultiAgentEnv``."""

from __future__ import annotations

import gymnasium as gym
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from rma3c_ray.envs import make_env

ENV_NAME = "rma3c_ray_mpe"


class RLlibMPEEnv(MultiAgentEnv):
    """``env_config`` holds ``make_env`` keyword arguments plus ``task`` (default ``cn``)."""

    def __init__(self, config: dict | None = None):
        super().__init__()
        config = dict(config or {})
        self.par_env = make_env(config.pop("task", "cn"), **config)
        self.possible_agents = list(self.par_env.possible_agents)
        self.agents = list(self.possible_agents)
        self.observation_spaces = {a: self.par_env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}
        self.observation_space = gym.spaces.Dict(self.observation_spaces)
        self.action_space = gym.spaces.Dict(self.action_spaces)

    def reset(self, *, seed=None, options=None):
        obs, infos = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        return obs, infos

    def step(self, action_dict):
        obs, rew, terms, truncs, infos = self.par_env.step(action_dict)
        self.agents = list(self.par_env.agents)
        terms["__all__"] = all(terms.values())
        truncs["__all__"] = all(truncs.values())
        return obs, rew, terms, truncs, infos

    def get_state(self):
        return self.par_env.true_state()


def register() -> str:
    """Register the env with Ray Tune under ``ENV_NAME``; returns the name."""
    from ray.tune.registry import register_env  # deferred: Ray is slow to import

    register_env(ENV_NAME, lambda cfg: RLlibMPEEnv(dict(cfg)))
    return ENV_NAME

"""The state-perturbation wrapper: agents see perturbed observations, the true ones stay in ``info``."""

from __future__ import annotations

import numpy as np
from pettingzoo.utils import BaseParallelWrapper

from rma3c_ray.perturbation.env_side import Perturbation
from rma3c_ray.errors import UserError


class PerturbedEnv(BaseParallelWrapper):
    """Wraps any task. ``perturbed_agents`` (default: all) are the agents whose observations the
    perturbation changes; every agent's ``info["true_obs"]`` holds its true observation (for centralized
    critics, replay buffers and logging) and ``info["perturbed"]`` says whether it was perturbed."""

    def __init__(self, env, perturbation: Perturbation | None = None, perturbed_agents=None):
        super().__init__(env)
        self.perturbation = perturbation or Perturbation()
        agents = list(env.possible_agents)
        if perturbed_agents is None:
            perturbed_agents = agents
        unknown = [a for a in perturbed_agents if a not in agents]
        if unknown:
            raise UserError(f"unknown agent(s) to perturb {unknown}; the task has {agents}")
        self.perturbed_agents = [a for a in agents if a in set(perturbed_agents)]
        self._active = self.perturbation.name != "none" and bool(self.perturbed_agents)
        self._flagged = frozenset(self.perturbed_agents) if self._active else frozenset()

    # ParallelEnv declares these at class level, so __getattr__ would not forward them
    @property
    def agents(self):
        return self.env.agents

    @property
    def possible_agents(self):
        return self.env.possible_agents

    @property
    def max_cycles(self):
        return self.env.max_cycles

    @max_cycles.setter
    def max_cycles(self, value):
        self.env.max_cycles = value

    @property
    def metadata(self):
        return self.env.metadata

    def _apply(self, obs, infos):
        perturbed = self.perturbation(obs, self.perturbed_agents) if self._active else obs
        flagged = self._flagged
        for a, o in obs.items():
            info = infos[a] if a in infos else infos.setdefault(a, {})
            info["true_obs"] = o
            info["perturbed"] = a in flagged
        return perturbed, infos

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.perturbation.reset(seed)
        return self._apply(obs, infos)

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        obs, infos = self._apply(obs, infos)
        return obs, rewards, terms, truncs, infos

    def true_state(self) -> np.ndarray:
        """Concatenation of all agents' TRUE observations (the centralized critic's input)."""
        return self.env.state()

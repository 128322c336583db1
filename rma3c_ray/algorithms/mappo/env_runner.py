"""MAPPO's env runner: RLlib's stock MultiAgentEnvRunner, on one torch thread.

The actor's forward pass per env step is a batch of (num_envs x n_agents) rows; at that size torch's intra-op
thread pool only adds synchronisation, and on a loaded 2-core machine a 2-thread LayerNorm or softmax call was
measured at ~400-570 us against ~10 us on one thread. The family's JointEnvRunner makes the same choice. With
``num_env_runners=0`` the runner lives in the driver, so this also applies to the driver's learner. (Ray already
starts remote runners with OMP_NUM_THREADS=1.)
As a PolicyRunner (``common.family``) it also tests an exported policy: ``episode_returns``."""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner


class MAPPOEnvRunner(MultiAgentEnvRunner):
    def __init__(self, config, **kwargs):
        torch.set_num_threads(1)
        super().__init__(config=config, **kwargs)

    def episode_returns(self, episodes: int) -> np.ndarray:
        """Returns (sum over agents and steps, paper units) of the next ``episodes`` finished episodes."""
        returns: list[float] = []
        per_call = int(self.config.num_envs_per_env_runner)
        while len(returns) < episodes:
            for ep in self.sample(num_episodes=min(per_call, episodes - len(returns))):
                if ep.is_done:
                    returns.append(float(ep.get_return()))
        return np.array(returns[:episodes])

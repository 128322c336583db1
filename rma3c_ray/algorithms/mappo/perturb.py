"""The "w/ chi*" perturbation of MAPPO's env runners: RMA3C's frozen adversaries as an env-side
``AdversaryPerturbation`` callable (agent_id, true obs) -> delta = d * tanh(chi*_i(o_i)).

MAPPO samples with RLlib's stock MultiAgentEnvRunner, so the perturbation is applied inside the env
(``PerturbedEnv``): the actor only ever receives the perturbed observation, while the true one stays in
``info["true_obs"]`` for the centralized value function. The adversaries are a numpy copy of the checkpoint's
``StackedMLP`` (agent i's slice, observation zero-padded to the largest observation size, padded outputs dropped),
so the callable is small, picklable (it travels to remote env runners inside ``env_config``) and needs no torch
call per step.
"""

from __future__ import annotations

import numpy as np


class FrozenChiStar:
    """chi*_i(o) of an RMA3C checkpoint: ReLU MLP slices of a StackedMLP state dict (weights.k: (n, in, out),
    biases.k: (n, 1, out)); returns d * tanh(chi*_i(pad(o)))[:obs_dim_i]."""

    def __init__(self, state_dict: dict, agents, obs_dims, d: float):
        n_layers = len([k for k in state_dict if k.startswith("weights.")])
        self.weights = [np.asarray(state_dict[f"weights.{k}"], np.float64) for k in range(n_layers)]
        self.biases = [np.asarray(state_dict[f"biases.{k}"], np.float64)[:, 0, :] for k in range(n_layers)]
        self.index = {a: i for i, a in enumerate(agents)}
        self.obs_dims = [int(x) for x in obs_dims]
        self.obs_max = int(self.weights[0].shape[1])
        self.d = float(d)

    @classmethod
    def from_checkpoint(cls, source: str, task_info: dict, d: float) -> "FrozenChiStar":
        from rma3c_ray.perturbation.chi_star import load_adversaries

        blob = load_adversaries(source, {"obs_dims": task_info["obs_dims"]})
        return cls(blob["state_dict"], task_info["agents"], task_info["obs_dims"], d)

    def raw(self, agent: str, obs: np.ndarray) -> np.ndarray:
        """chi*_i(o) before the tanh."""
        i = self.index[agent]
        x = np.zeros(self.obs_max)
        x[: obs.size] = np.asarray(obs, np.float64).reshape(-1)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w[i] + b[i]
            if k < last:
                x = np.maximum(x, 0.0)
        return x[: self.obs_dims[i]]

    def __call__(self, agent: str, obs: np.ndarray) -> np.ndarray:
        return (self.d * np.tanh(self.raw(agent, obs))).astype(np.float32).reshape(np.shape(obs))

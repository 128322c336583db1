"""MAPPO's two RL modules: a shared actor (on the env runners and the learner) and a centralized value
function (learner only).

``POLICY_ID``  SharedActorModule: every agent maps to it; input is the agent's own observation as the env
               runner hands it over (perturbed under "w/ N" / "w/ chi*"); output: Categorical logits.
``CRITIC_ID``  CentralValueModule: ``RLModuleSpec(learner_only=True)``, so RLlib never builds it on an env
               runner; input is the concatenation of ALL agents' TRUE observations at one timestep (column
               ``CENTRAL_OBS``, assembled in the learner connector from ``info["true_obs"]``), output: V in
               normalised units, with the running value normaliser (``ValueNorm``) as buffers.
               It also declares every one of its parts non-inference, so an ``inference_only`` state of the
               learner's module (what RLlib syncs to env runners) holds none of its weights.

Network shape, as in marlbenchmark/on-policy's MLPBase (``use_feature_normalization``, ``use_ReLU``,
``use_orthogonal``): LayerNorm on the input, then per hidden layer Linear -> ReLU -> LayerNorm, orthogonal
init (gain sqrt(2), bias 0), output layer orthogonal with gain 0.01 (actor, ``--gain 0.01``) or 1 (critic).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, ValueFunctionAPI
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.core.rl_module.torch import TorchRLModule
from torch import nn

POLICY_ID = "shared_policy"
CRITIC_ID = "central_vf"
CENTRAL_OBS = "central_obs"


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, *, out_gain: float, layer_norm: bool = True) -> nn.Sequential:
    """marlbenchmark's MLPBase + output layer (see the module docstring)."""
    layers: list[nn.Module] = [nn.LayerNorm(in_dim)] if layer_norm else []
    relu_gain = nn.init.calculate_gain("relu")
    prev = in_dim
    for h in hidden:
        lin = nn.Linear(prev, h)
        nn.init.orthogonal_(lin.weight, gain=relu_gain)
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.ReLU()] + ([nn.LayerNorm(h)] if layer_norm else [])
        prev = h
    out = nn.Linear(prev, out_dim)
    nn.init.orthogonal_(out.weight, gain=out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class ValueNorm(nn.Module):
    """marlbenchmark's ValueNorm (``use_valuenorm``; PopArt off): debiased running mean / mean-square of the
    value targets, decay ``beta`` per update (per_element_update False), variance floored at 1e-2. The state
    lives in buffers, so it is part of the module's state and of every checkpoint."""

    def __init__(self, beta: float = 0.99999, epsilon: float = 1e-5):
        super().__init__()
        self.beta, self.epsilon = float(beta), float(epsilon)
        self.register_buffer("running_mean", torch.zeros(()))
        self.register_buffer("running_mean_sq", torch.zeros(()))
        self.register_buffer("debiasing_term", torch.zeros(()))

    def mean_var(self) -> tuple[torch.Tensor, torch.Tensor]:
        debias = self.debiasing_term.clamp(min=self.epsilon)
        mean = self.running_mean / debias
        var = (self.running_mean_sq / debias - mean ** 2).clamp(min=1e-2)
        return mean, var

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.detach().to(self.running_mean.dtype)
        w = self.beta
        self.running_mean.mul_(w).add_(x.mean() * (1.0 - w))
        self.running_mean_sq.mul_(w).add_((x ** 2).mean() * (1.0 - w))
        self.debiasing_term.mul_(w).add_(1.0 - w)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self.mean_var()
        return (x - mean) / torch.sqrt(var)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self.mean_var()
        return x * torch.sqrt(var) + mean


class SharedActorModule(TorchRLModule):
    """The shared actor pi(a | o_i): one network for all agents (marlbenchmark ``share_policy``).
    model_config: hidden (list), layer_norm (bool), out_gain (float)."""

    def setup(self):
        cfg = self.model_config
        obs_dim = int(np.prod(self.observation_space.shape))
        self.pi = mlp(obs_dim, cfg["hidden"], int(self.action_space.n), out_gain=float(cfg.get("out_gain", 0.01)),
                      layer_norm=bool(cfg.get("layer_norm", True)))

    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return {Columns.ACTION_DIST_INPUTS: self.pi(batch[Columns.OBS])}


class CentralValueModule(TorchRLModule, ValueFunctionAPI, InferenceOnlyAPI):
    """V(o_1, ..., o_n) on the agents' TRUE observations, in normalised units (``value_norm`` maps to and from
    return units). model_config: hidden, layer_norm, value_norm_beta."""

    def setup(self):
        cfg = self.model_config
        in_dim = int(np.prod(self.observation_space.shape))
        self.vf = mlp(in_dim, cfg["hidden"], 1, out_gain=1.0, layer_norm=bool(cfg.get("layer_norm", True)))
        self.value_norm = ValueNorm(beta=float(cfg.get("value_norm_beta", 0.99999)))

    def compute_values(self, batch: dict[str, Any], embeddings=None) -> torch.Tensor:
        return self.vf(batch[CENTRAL_OBS]).squeeze(-1)

    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return {Columns.VF_PREDS: self.compute_values(batch)}

    def get_non_inference_attributes(self) -> list[str]:
        return ["vf", "value_norm"]


def module_specs(obs_dims: Sequence[int], act_dim: int, hidden: Sequence[int], *, layer_norm: bool = True,
                 value_norm_beta: float = 0.99999) -> dict[str, RLModuleSpec]:
    """The two module specs: the shared actor on one agent's observation, the learner-only critic on the
    concatenation of all agents' observations."""
    low = np.full(obs_dims[0], -math.inf, np.float32)
    obs_space = gym.spaces.Box(low, -low, dtype=np.float32)
    central = int(sum(obs_dims))
    central_space = gym.spaces.Box(np.full(central, -math.inf, np.float32), np.full(central, math.inf, np.float32),
                                   dtype=np.float32)
    act_space = gym.spaces.Discrete(int(act_dim))
    hidden = [int(h) for h in hidden]
    return {
        POLICY_ID: RLModuleSpec(module_class=SharedActorModule, observation_space=obs_space, action_space=act_space,
                                model_config={"hidden": hidden, "layer_norm": layer_norm, "out_gain": 0.01}),
        CRITIC_ID: RLModuleSpec(module_class=CentralValueModule, observation_space=central_space,
                                action_space=act_space, learner_only=True,
                                model_config={"hidden": hidden, "layer_norm": layer_norm,
                                              "value_norm_beta": value_norm_beta}),
    }

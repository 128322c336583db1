"""The RL module of the MADDPG family: every agent's actor, centralized critic (and, for RMA3C, state
adversary) in ONE module whose parameters are stacked over agents, so the learner runs all agents in
batched matmuls. Env runners build it ``inference_only``: actors (+ adversaries) only."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI
from ray.rllib.core.rl_module.torch import TorchRLModule

from rma3c_ray.algorithms.core import JointNets, sample_gumbel_softmax

MODULE_ID = "joint"
LEARNER_ONLY = ("nets.critics", "nets.target_actors", "nets.target_critics", "nets.target_adversaries")


class JointModule(TorchRLModule, InferenceOnlyAPI):
    """model_config: obs_dims (list), act_dim, hidden (list), adversary (bool), init ("torch" | "glorot"),
    budget_scale (per-agent lists, the threat model's radius scale; None: the paper's)."""

    def setup(self):
        cfg = self.model_config
        self.nets = JointNets(list(cfg["obs_dims"]), int(cfg["act_dim"]), hidden=tuple(cfg["hidden"]),
                              adversary=bool(cfg["adversary"]), init=cfg.get("init", "torch"),
                              budget_scale=cfg.get("budget_scale"))
        if self.inference_only:
            for attr in LEARNER_ONLY:
                name = attr.split(".", 1)[1]
                if getattr(self.nets, name, None) is not None:
                    setattr(self.nets, name, None)

    def get_non_inference_attributes(self):
        return list(LEARNER_ONLY)

    def _forward(self, batch, **kwargs):
        raise NotImplementedError("JointModule is driven by JointEnvRunner.act() and the family's learner")

    @torch.no_grad()
    def act(self, obs: torch.Tensor, *, d: float, perturber=None, use_own_adversary: bool = True,
            explore: bool = True, generator=None, own_mask: torch.Tensor | None = None):
        """obs (n, E, obs_max) TRUE observations -> (soft actions (n, E, act_dim), perturbed obs).
        The agent sees o + d*tanh(chi(o)) with its own adversary (RMA3C training) or the fixed perturber
        (baselines; any policy at evaluation). ``own_mask`` (1, E, 1) bool: the env copies that act under the
        own adversary (the others see o; None: all)."""
        nets = self.nets
        if use_own_adversary and nets.adversaries is not None:
            seen = nets.perturb(obs, d)
            if own_mask is not None:
                seen = torch.where(own_mask, seen, obs)
        elif perturber is not None:
            seen = perturber(nets, obs, target=False, generator=generator)
        else:
            seen = obs
        logits = nets.actors(seen)
        if explore:
            return sample_gumbel_softmax(logits, generator=generator), seen
        return torch.softmax(logits, dim=-1), seen


def module_spec_kwargs(obs_dims, act_dim, hidden, adversary, init: str = "torch", budget_scale=None) -> dict:
    """Arguments for an RLModuleSpec of JointModule (spaces are informational: the module reads model_config)."""
    total = int(np.sum(obs_dims))
    return dict(
        module_class=JointModule,
        observation_space=gym.spaces.Box(-np.inf, np.inf, (total,), np.float32),
        action_space=gym.spaces.Box(0.0, 1.0, (len(obs_dims) * act_dim,), np.float32),
        model_config={"obs_dims": list(map(int, obs_dims)), "act_dim": int(act_dim), "hidden": list(hidden),
                      "adversary": bool(adversary), "init": init, "budget_scale": budget_scale},
    )

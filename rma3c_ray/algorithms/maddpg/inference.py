"""The exported policy of the MADDPG family (MADDPG, M3DDPG, RMA3C) as a pure-torch function: no Ray, no env.
What the logged MLflow model runs (``runs.models``): per-agent observations in, the actors' action probabilities
out, and for RMA3C the adversaries' perturbed observations rho_i = o_i + d tanh(chi_i(o_i)) (paper Def. 3.1)."""

from __future__ import annotations

import numpy as np
import torch

from rma3c_ray.algorithms.core import JointNets
from rma3c_ray.envs.threat import budget_scale

CRITIC_PREFIX = "nets.critics."  # policy files since the attack suite also hold the critics (``critic_q``)


class JointPolicy:
    """Actors (and adversaries) of a ``policy.pt`` blob of the MADDPG family."""

    def __init__(self, blob: dict):
        meta, sd = blob["meta"], blob["state_dict"]
        self.obs_dims = [int(k) for k in meta["obs_dims"]]
        self.agents = list(meta.get("agents") or [f"agent_{i}" for i in range(len(self.obs_dims))])
        last = max(int(k.rsplit(".", 1)[1]) for k in sd if k.startswith("nets.actors.weights."))
        self.act_dim = int(sd[f"nets.actors.weights.{last}"].shape[-1])
        self.d = float(meta["settings"]["d"])
        self.has_adversary = any(k.startswith("nets.adversaries.") for k in sd)
        self.has_critics = any(k.startswith(CRITIC_PREFIX) for k in sd)
        s = meta["settings"]
        threat = (s.get("perturb_scope", "all"), s.get("d_units", "abs"), s.get("attacked_agents", "all"))
        scale = None if threat == ("all", "abs", "all") else budget_scale(  # perturbed(): the run's threat model
            meta["task"], self.agents, self.obs_dims, threat[0], threat[1], None if threat[2] == "all" else threat[2])
        self.nets = JointNets(self.obs_dims, self.act_dim, hidden=tuple(s["hidden"]), adversary=self.has_adversary,
                              budget_scale=scale)
        own = {k[len("nets."):]: v for k, v in sd.items() if k.startswith("nets.")}
        # the export holds what the env runners act with (actors, adversaries, the mask): no critics or targets
        missing, unexpected = self.nets.load_state_dict(own, strict=False)
        needed = [k for k in missing if k.startswith(("actors.", "adversaries."))]
        if needed or unexpected:
            raise ValueError(f"policy state does not match its networks: missing {needed}, unexpected {unexpected}")
        self.nets.eval()

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Padded (n, B, obs_max) -> the actors' logits (n, B, act_dim); differentiable in x (the attacks)."""
        return self.nets.actors(x, frozen=True)

    def critic_q(self, obs: torch.Tensor, joint: torch.Tensor) -> torch.Tensor:
        """Q_i(o, a^i) for padded TRUE observations (n, B, obs_max) and one joint action per critic
        (n, B, n, act_dim) -> (n, B)."""
        x = self.nets.critic_input(self.nets.flat_obs(obs), joint)
        return self.nets.critics(x, frozen=True).squeeze(-1)

    def _padded(self, obs: list[np.ndarray]) -> torch.Tensor:
        return self.nets.pad([torch.as_tensor(np.asarray(o, np.float32)) for o in obs])

    @torch.no_grad()
    def action_probs(self, obs: list[np.ndarray]) -> list[np.ndarray]:
        """Per agent (B, obs_dims[i]) -> (B, act_dim): softmax of the actor's logits (the training runners sample
        a Gumbel-softmax around these; this is the policy's mean action)."""
        logits = self.nets.actors(self._padded(obs))
        return [p.numpy() for p in torch.softmax(logits, dim=-1)]

    @torch.no_grad()
    def perturbed(self, obs: list[np.ndarray], d: float | None = None) -> list[np.ndarray]:
        """Per agent (B, obs_dims[i]) -> rho_i (B, obs_dims[i]) at budget ``d`` (default: the training d)."""
        if not self.has_adversary:
            raise ValueError("this policy has no adversaries (only RMA3C trains its own)")
        rho = self.nets.perturb(self._padded(obs), self.d if d is None else float(d))
        return [rho[i, :, :k].numpy() for i, k in enumerate(self.obs_dims)]

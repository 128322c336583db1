"""MAPPO's exported policy (the shared actor) as a pure-torch function for the logged MLflow model
(``runs.models``): per-agent observations in, the categorical action probabilities out. MAPPO trains no
adversary of its own."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from rma3c_ray.algorithms.mappo.module import mlp


class SharedPolicy:
    has_adversary = False

    def __init__(self, blob: dict):
        meta, sd = blob["meta"], blob["state_dict"]
        s = meta["settings"]
        self.obs_dims = [int(k) for k in meta["obs_dims"]]
        self.agents = list(meta.get("agents") or [f"agent_{i}" for i in range(len(self.obs_dims))])
        last = max(int(k.split(".")[1]) for k in sd if k.startswith("pi.") and k.endswith(".weight"))
        self.act_dim = int(sd[f"pi.{last}.weight"].shape[0])
        self.d = float(s["d"])
        self.net = nn.Module()
        self.net.pi = mlp(self.obs_dims[0], s["hidden"], self.act_dim, out_gain=0.01, layer_norm=bool(s["layer_norm"]))
        self.net.load_state_dict({k: torch.as_tensor(v) for k, v in sd.items()})
        self.net.eval()

    @torch.no_grad()
    def action_probs(self, obs: list[np.ndarray]) -> list[np.ndarray]:
        """Per agent (B, obs_dim) -> (B, act_dim): softmax of the shared actor's logits (training samples them)."""
        return [torch.softmax(self.net.pi(torch.as_tensor(np.asarray(o, np.float32))), -1).numpy() for o in obs]

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Padded (n, B, obs_max) -> the shared actor's logits per agent (n, B, act_dim); differentiable in x."""
        return torch.stack([self.net.pi(x[i, :, :k]) for i, k in enumerate(self.obs_dims)])

    def perturbed(self, obs, d=None):
        raise ValueError("this policy has no adversaries (only RMA3C trains its own)")

"""The baselines' fixed training perturbations as a ``Perturber`` (see update.py): "w/ N" and "w/ chi*"."""

from __future__ import annotations

import math

import torch
from torch import nn


class FixedPerturber(nn.Module):
    """mode: ``none`` | ``noise`` | ``adversary``; ``obs_mask`` (n, 1, obs_max) marks real (unpadded) dims."""

    def __init__(self, mode: str, d: float, obs_mask: torch.Tensor, *, noise_std: float = 0.5,
                 noise_low: float = -1.0, noise_high: float = 1.0, adversary: nn.Module | None = None,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.mode, self.d = mode, float(d)
        self.register_buffer("obs_mask", obs_mask.clone())
        self.std, self.low, self.high = float(noise_std), float(noise_low), float(noise_high)
        ndtr = lambda x: 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))  # noqa: E731
        self._cdf = (ndtr(self.low / self.std), ndtr(self.high / self.std))
        self.adversary = adversary
        self.generator = generator
        if adversary is not None:
            for p in adversary.parameters():
                p.requires_grad_(False)

    def forward(self, nets, obs: torch.Tensor, target: bool = False, generator=None) -> torch.Tensor:
        if self.mode == "none" or self.d == 0.0:
            return obs
        if self.mode == "noise":
            # truncated normal by inverse CDF: eps = std * Phi^-1(U(Phi(l/std), Phi(u/std)))
            u = torch.rand(obs.shape, generator=generator or self.generator, device=obs.device, dtype=obs.dtype)
            u = self._cdf[0] + (self._cdf[1] - self._cdf[0]) * u
            eps = (self.std * torch.special.ndtri(u)).clamp(self.low, self.high)
            return obs + self.d * eps * self.obs_mask
        # frozen chi*: o + d * tanh(chi*(o)), the RMA3C adversary parameterisation
        return obs + self.d * torch.tanh(self.adversary(obs, frozen=True)) * self.obs_mask

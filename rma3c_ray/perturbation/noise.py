"""The random state noise of "w/ N" as one description, shared by the numpy sampler (env side,
``env_side.NoisePerturbation``) and the torch sampler (learner and env runners, ``torch_perturber.NoisePerturber``).

rho = o + d * eps, eps ~ N(0, std^2) truncated to [low, high] per coordinate (the paper's lambda, l, u;
defaults 0.5, -1, 1). Each sampler draws U(0, 1) from its own generator (numpy or torch) and maps it with
``TruncatedNormal.from_uniform``: exact inverse-CDF sampling, eps = std * Phi^-1(U(Phi(l/std), Phi(u/std))).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from scipy.special import ndtr

from rma3c_ray.errors import UserError


@dataclass(frozen=True)
class TruncatedNormal:
    """N(0, std^2) truncated to [low, high]; validated on construction (a bad value is a UserError)."""

    std: float = 0.5
    low: float = -1.0
    high: float = 1.0
    cdf_low: float = field(init=False, repr=False)   # Phi(low / std)
    cdf_high: float = field(init=False, repr=False)  # Phi(high / std)

    def __post_init__(self):
        std, low, high = float(self.std), float(self.low), float(self.high)
        if not (math.isfinite(std) and std > 0):
            raise UserError(f"noise std (lambda) must be > 0, got {std}")
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise UserError(f"noise bounds need low < high, got [{low}, {high}]")
        for name, value in (("std", std), ("low", low), ("high", high),
                            ("cdf_low", float(ndtr(low / std))), ("cdf_high", float(ndtr(high / std)))):
            object.__setattr__(self, name, value)

    @property
    def inside_unit_ball(self) -> bool:
        """|l|, |u| <= 1: the noise d * eps already lies in the L-inf ball of radius d (no projection needed)."""
        return max(abs(self.low), abs(self.high)) <= 1.0

    def from_uniform(self, u01, ndtri, clip):
        """eps for U(0, 1) draws ``u01`` (a numpy array or a torch tensor): the inverse-CDF transform, with the
        backend's ``ndtri`` (scipy.special.ndtri / torch.special.ndtri) and ``clip`` (np.clip / torch.clamp).
        The clip only guards the last ulp: the quantile already lies in [low, high]."""
        u = self.cdf_low + (self.cdf_high - self.cdf_low) * u01
        return clip(self.std * ndtri(u), self.low, self.high)

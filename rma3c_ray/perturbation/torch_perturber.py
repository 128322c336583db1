"""The torch perturbation: the one formula of a learned adversary's perturbation, and the baselines' fixed
training perturbations ("w/ N", "w/ chi*") as perturbers.

``perturb_obs`` is the adversary parameterisation of the paper (section 3, Def. 3.1, and its RMA3C
actor-critic): rho_i = o_i + d * tanh(chi_i(o_i)). The tanh keeps rho_i in the admissible set, the L-inf ball
of radius d around o_i, without a projection; ``mask`` keeps zero-padded observation coordinates at zero.
Every user calls it: RMA3C's own adversaries (``JointNets.perturb``, the simultaneous GDA step), the frozen
chi* of the baselines in the learner and the env runners (``ChiStarPerturber``) and MAPPO's env-side chi*
(``EnvSideChiStar``).

A perturber is called as ``perturber(nets, obs, target=False, generator=None) -> obs'`` on true observations
(n, B, obs_max), zero padded; ``nets`` is the caller's network bundle (unused by the fixed perturbers).
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from rma3c_ray.perturbation.noise import TruncatedNormal
from rma3c_ray.perturbation.spec import check_budget


def adversary_delta(chi_out: torch.Tensor, d: float, mask: torch.Tensor | None = None) -> torch.Tensor:
    """delta = d * tanh(chi(o)) [* mask]: the perturbation a learned adversary adds, |delta| <= d."""
    delta = d * torch.tanh(chi_out)
    return delta if mask is None else delta * mask


def perturb_obs(obs: torch.Tensor, chi_out: torch.Tensor, d: float, mask: torch.Tensor | None = None,
                on_delta: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """rho = o + d * tanh(chi(o)) * mask. ``on_delta`` maps delta before it is added (the simultaneous GDA
    step reverses its gradient there)."""
    delta = adversary_delta(chi_out, d, mask)
    return obs + (delta if on_delta is None else on_delta(delta))


class TorchPerturber(nn.Module):
    """A fixed training perturbation (no parameters that train). ``obs_mask`` (n, 1, obs_max) marks real
    (unpadded) coordinates. ``mode``: its name in a ``--perturb`` spec (``spec.PERTURB_MODES``)."""

    mode = "none"

    def __init__(self, d: float, obs_mask: torch.Tensor):
        super().__init__()
        self.d = check_budget(d)
        self.register_buffer("obs_mask", obs_mask.clone())

    def forward(self, nets, obs: torch.Tensor, target: bool = False, generator=None) -> torch.Tensor:
        raise NotImplementedError


class NoisePerturber(TorchPerturber):
    """"w/ N": rho = o + d * eps * mask, eps ~ TruncatedNormal (numpy twin: ``env_side.NoisePerturbation``).
    Draws from ``generator`` if given, else from the one given at construction (else the global RNG)."""

    mode = "noise"

    def __init__(self, d: float, obs_mask: torch.Tensor, *, noise_std: float = 0.5, noise_low: float = -1.0,
                 noise_high: float = 1.0, generator: torch.Generator | None = None):
        super().__init__(d, obs_mask)
        self.noise = TruncatedNormal(noise_std, noise_low, noise_high)
        self.generator = generator

    def forward(self, nets, obs, target=False, generator=None):
        if self.d == 0.0:
            return obs
        u = torch.rand(obs.shape, generator=generator or self.generator, device=obs.device, dtype=obs.dtype)
        eps = self.noise.from_uniform(u, torch.special.ndtri, torch.clamp)
        if not self.noise.inside_unit_ball:  # bounds wider than +-1: projected onto the ball, as the numpy twin
            eps = eps.clamp(-1.0, 1.0)
        return obs + self.d * eps * self.obs_mask


class ChiStarPerturber(TorchPerturber):
    """"w/ chi*": a trained adversary, frozen: rho = o + d * tanh(chi*(o)) * mask (``perturb_obs``). The
    adversary maps (n, B, obs_max) -> (n, B, obs_max) (a stacked MLP of an RMA3C checkpoint); its parameters
    are frozen here. ``target`` is ignored: chi* has no target copy."""

    mode = "adversary"

    def __init__(self, d: float, obs_mask: torch.Tensor, adversary: nn.Module):
        super().__init__(d, obs_mask)
        self.adversary = adversary
        for p in adversary.parameters():
            p.requires_grad_(False)

    def forward(self, nets, obs, target=False, generator=None):
        if self.d == 0.0:
            return obs
        return perturb_obs(obs, self.adversary(obs), self.d, self.obs_mask)


class NoiseThenPerturber(TorchPerturber):
    """``noise+adversary``: the noise first, then the adversary on the noised observation,
    rho = o~ + d tanh(chi(o~)) * mask with o~ = o + d eps * mask. That is the authors' RMA3C ``action()`` with
    noise enabled (their "RMA3C w/ N"): |rho - o| can reach 2d, outside the ball of Def. 3.1, as in their code."""

    mode = "noise+adversary"

    def __init__(self, noise: NoisePerturber, adversary: ChiStarPerturber):
        super().__init__(adversary.d, adversary.obs_mask)
        self.noise, self.adversary = noise, adversary

    def forward(self, nets, obs, target=False, generator=None):
        return self.adversary(nets, self.noise(nets, obs, target, generator), target, generator)


class EnvSideChiStar:
    """chi* as an env-side adversary for ``AdversaryPerturbation`` (MAPPO, which perturbs inside the env): a thin
    wrapper of ``ChiStarPerturber`` (same network, same formula, float32). ``deltas`` perturbs all agents of one
    env step in one forward pass; ``(agent_id, true obs) -> delta`` is the per-agent form. Picklable (it
    travels to remote env runners inside ``env_config``)."""

    def __init__(self, perturber: ChiStarPerturber, agents: Sequence[str]):
        self.perturber = perturber
        self.index = {a: i for i, a in enumerate(agents)}
        self.d = perturber.d
        self._wb = None

    @torch.inference_mode()  # lighter than no_grad; the result leaves as numpy
    def _padded_deltas(self, obs: Mapping[str, np.ndarray], agents: Sequence[str]) -> np.ndarray:
        mask = self.perturber.obs_mask  # (n, 1, obs_max)
        x = np.zeros(tuple(mask.shape), np.float32)  # padded in numpy: fewer torch calls (~10 us each)
        for a in agents:
            o = np.asarray(obs[a]).reshape(-1)
            x[self.index[a], 0, :o.size] = o
        h = torch.from_numpy(x)
        layers = self._layers()
        for k, (w, b) in enumerate(layers):  # the adversary's own forward, on weights read once
            h = torch.baddbmm(b, h, w)
            if k < len(layers) - 1:
                h = h.relu_()
        return adversary_delta(h, self.perturber.d, mask).numpy()

    def _layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        # one env step is a forward this small that reading the parameter lists through the module costs about
        # half of it (97 -> 45 us per cn step measured): detached views, taken once (they share the weights)
        if self._wb is None:
            adv = self.perturber.adversary
            self._wb = [(w.detach(), b.detach()) for w, b in zip(adv.weights, adv.biases)]
        return self._wb

    def deltas(self, obs: Mapping[str, np.ndarray], agents: Sequence[str]) -> dict[str, np.ndarray]:
        """delta_i = d * tanh(chi*_i(o_i)) for every agent in ``agents`` (float32, the shape of o_i)."""
        out = self._padded_deltas(obs, agents)
        return {a: out[self.index[a], 0, :np.size(obs[a])].reshape(np.shape(obs[a])) for a in agents}

    def __call__(self, agent: str, obs: np.ndarray) -> np.ndarray:
        return self.deltas({agent: obs}, [agent])[agent]

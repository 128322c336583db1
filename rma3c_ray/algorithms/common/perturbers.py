"""Fixed training perturbations for the baselines: "w/ N" (truncated normal noise) and "w/ chi*" (an RMA3C
run's adversaries, loaded and frozen). The same object perturbs observations in the env runners (what the
actor acts on) and in the learner (target actions and policy-gradient input, as the authors do for w/ N)."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from rma3c_ray.errors import UserError

ADVERSARY_FILE = "adversaries.pt"


class FixedPerturber(nn.Module):
    """mode: ``none`` | ``noise`` | ``adversary``; ``obs_mask`` (n, 1, obs_max) marks real (unpadded) dims."""

    def __init__(self, mode: str, d: float, obs_mask: torch.Tensor, *, noise_std: float = 0.5,
                 noise_low: float = -1.0, noise_high: float = 1.0, adversary: nn.Module | None = None):
        super().__init__()
        self.mode, self.d = mode, float(d)
        self.register_buffer("obs_mask", obs_mask.clone())
        self.std, self.low, self.high = float(noise_std), float(noise_low), float(noise_high)
        ndtr = lambda x: 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))  # noqa: E731
        self._cdf = (ndtr(self.low / self.std), ndtr(self.high / self.std))
        self.adversary = adversary
        if adversary is not None:
            for p in adversary.parameters():
                p.requires_grad_(False)

    def forward(self, nets, obs: torch.Tensor, target: bool = False, generator=None) -> torch.Tensor:
        if self.mode == "none" or self.d == 0.0:
            return obs
        if self.mode == "noise":
            # truncated normal by inverse CDF: eps = std * Phi^-1(U(Phi(l/std), Phi(u/std)))
            u = torch.rand(obs.shape, generator=generator, device=obs.device, dtype=obs.dtype)
            u = self._cdf[0] + (self._cdf[1] - self._cdf[0]) * u
            eps = (self.std * torch.special.ndtri(u)).clamp(self.low, self.high)
            return obs + self.d * eps * self.obs_mask
        # frozen chi*: o + d * tanh(chi*(o)), the RMA3C adversary parameterisation
        return obs + self.d * torch.tanh(self.adversary(obs, frozen=True)) * self.obs_mask


def save_adversaries(path: Path, state_dict: dict, meta: dict) -> None:
    """Export a run's adversaries (a StackedMLP state dict) next to its checkpoint, for baselines trained
    or tested w/ chi*. Temp file + rename: a kill mid-write leaves no half file."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"state_dict": {k: torch.as_tensor(v).detach().cpu() for k, v in state_dict.items()},
                "meta": meta}, tmp)
    tmp.replace(path)


def load_adversaries(source: str, expect: dict) -> dict:
    """Load chi* from an RMA3C checkpoint directory (or the adversaries.pt file itself). ``expect`` holds the
    task's ``obs_dims`` and ``n_agents``; a mismatch (a checkpoint from another task) is a UserError."""
    p = Path(source)
    f = p / ADVERSARY_FILE if p.is_dir() else p
    if not f.is_file():
        raise UserError(f"no RMA3C adversaries at {source!r} (expected a checkpoint directory with {ADVERSARY_FILE})")
    try:
        blob = torch.load(f, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is bad input
        raise UserError(f"cannot read adversaries from {f}: {type(e).__name__}") from None
    meta = blob.get("meta", {})
    if list(meta.get("obs_dims", [])) != list(expect["obs_dims"]):
        raise UserError(f"adversaries at {source!r} were trained on task {meta.get('task')!r} with observation "
                        f"sizes {meta.get('obs_dims')}; this run's task needs {list(expect['obs_dims'])}")
    return blob


def build_perturber(config, nets, device="cpu") -> FixedPerturber | None:
    """The training perturbation a config asks for (``train_perturb``), or None (none / RMA3C's own chi)."""
    from rma3c_ray.algorithms.core import StackedMLP
    from rma3c_ray.envs import parse_perturb

    spec = parse_perturb(config.train_perturb)
    if spec.mode == "none":
        return None
    mask = nets.obs_mask.detach().to(device)
    if spec.mode == "noise":
        return FixedPerturber("noise", config.d, mask, noise_std=config.noise_std, noise_low=config.noise_low,
                              noise_high=config.noise_high).to(device)
    info = config.task_info()
    blob = load_adversaries(spec.source, {"obs_dims": info["obs_dims"]})
    meta = blob["meta"]
    obs_max = max(info["obs_dims"])
    adv = StackedMLP(len(info["obs_dims"]), obs_max, obs_max, tuple(meta["hidden"]), in_dims=info["obs_dims"],
                     out_dims=info["obs_dims"])
    adv.load_state_dict(blob["state_dict"])
    return FixedPerturber("adversary", config.d, mask, adversary=adv).to(device)

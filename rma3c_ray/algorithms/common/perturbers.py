"""The baselines' fixed training perturbation ("w/ N", "w/ chi*") of a config, as the torch perturber. The same
perturber acts in the env runners (what the actor acts on) and in the learner (target actions and the
policy-gradient input, as the authors do for w/ N); MAPPO wraps the chi* one for use inside the env
(``mappo.perturb.FrozenChiStar``).

A chi* is a trained RMA3C adversary (a checkpoint), or ``random[:seed]``: a freshly initialised adversary with
the authors' initialisation (Glorot-uniform weights, zero biases) at the shape of RMA3C's, frozen. That is what
the authors' "w/ chi*" baselines most likely faced: their script restores chi* and then runs the variable
initialiser over it (docs/algorithms.md, "The authors' protocol")."""

from __future__ import annotations

from typing import Sequence

import torch

from rma3c_ray.algorithms.core.nets import StackedMLP
from rma3c_ray.perturbation.chi_star import Resolver, load_adversaries
from rma3c_ray.perturbation.spec import PerturbSpec, parse_perturb
from rma3c_ray.perturbation.torch_perturber import ChiStarPerturber, NoisePerturber, NoiseThenPerturber, TorchPerturber

RANDOM_CHI_HIDDEN = (64, 64)  # a random chi* has the shape of RMA3C's adversary at the paper's settings


def adversary_network(state_dict: dict, obs_dims: Sequence[int]) -> StackedMLP:
    """The adversaries chi (a StackedMLP state dict: weights.k (n, in, out), biases.k (n, 1, out)) as the
    StackedMLP they were trained as; the hidden sizes are read off the weights."""
    n_layers = len([k for k in state_dict if k.startswith("weights.")])
    obs_max = max(obs_dims)
    hidden = tuple(int(state_dict[f"weights.{k}"].shape[-1]) for k in range(n_layers - 1))
    with torch.random.fork_rng(devices=[]):  # its random init is overwritten at once: the seeded stream stays as it was
        net = StackedMLP(len(obs_dims), obs_max, obs_max, hidden, in_dims=obs_dims, out_dims=obs_dims)
    net.load_state_dict({k: torch.as_tensor(v) for k, v in state_dict.items()})
    return net


def padded_budget(obs_dims: Sequence[int], scale=None) -> torch.Tensor:
    """(n, 1, obs_max): 1 (or the threat model's scale b_i, ``envs.threat``) on each agent's real coordinates, 0
    on the padding."""
    mask = torch.zeros(len(obs_dims), 1, max(obs_dims))
    for i, k in enumerate(obs_dims):
        mask[i, 0, :k] = 1.0 if scale is None else torch.as_tensor(list(scale[i]), dtype=mask.dtype)
    return mask


def chi_star_perturber(adversaries: StackedMLP, d: float, scale=None) -> ChiStarPerturber:
    """"w/ chi*" with these (frozen) adversaries; its budget marks each agent's real observation coordinates (times
    the threat model's ``scale``, None: 1)."""
    return ChiStarPerturber(d, padded_budget(adversaries.in_dims, scale), adversaries)


def random_adversary_state(obs_dims: Sequence[int], seed: int) -> dict:
    """The state dict of a fresh adversary (``random[:seed]``): Glorot-uniform weights, zero biases, drawn from a
    generator of its own (the same seed gives the same network, and no global RNG stream moves)."""
    g = torch.Generator().manual_seed(int(seed))
    net = StackedMLP(len(obs_dims), max(obs_dims), max(obs_dims), RANDOM_CHI_HIDDEN, in_dims=obs_dims,
                     out_dims=obs_dims, generator=g, init="glorot")
    return {k: v.detach() for k, v in net.state_dict().items()}


def chi_star_state(source: str, task_info: dict, resolve: Resolver | None = None) -> dict:
    """The adversaries' state dict of a chi* source: ``random[:seed]``, or an RMA3C checkpoint checked against
    the task's observation sizes (another task's chi* is a UserError; ``resolve``: see ``chi_star.load_policy``)."""
    seed = PerturbSpec("adversary", source).random_seed
    if seed is not None:
        return random_adversary_state(task_info["obs_dims"], seed)
    return load_adversaries(source, {"obs_dims": task_info["obs_dims"]}, resolve)["state_dict"]


def load_chi_star(source: str, task_info: dict, d: float, resolve: Resolver | None = None,
                  scale=None) -> ChiStarPerturber:
    """``chi_star_perturber`` of a chi* source (``chi_star_state``)."""
    return chi_star_perturber(adversary_network(chi_star_state(source, task_info, resolve), task_info["obs_dims"]),
                              d, scale)


def build_perturber(config, nets, device="cpu", rollouts: bool = False) -> TorchPerturber | None:
    """The training perturbation a config asks for (``train_perturb``), or None (none / RMA3C's own chi).
    ``rollouts``: for the env runners, where a "w/ N" config with ``noise_in_rollouts`` false acts clean."""
    spec = parse_perturb(config.train_perturb)
    if spec.mode == "none" or (rollouts and spec.mode == "noise" and not config.noise_in_rollouts):
        return None
    noise = NoisePerturber(config.d, nets.budget.detach(), noise_std=config.noise_std,
                           noise_low=config.noise_low, noise_high=config.noise_high)
    if spec.mode == "noise":
        return noise.to(device)
    chi = load_chi_star(spec.source, config.task_info(), config.d, scale=config.budget_scale())
    return (NoiseThenPerturber(noise, chi) if spec.mode == "noise+adversary" else chi).to(device)

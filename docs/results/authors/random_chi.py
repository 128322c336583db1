"""What a fresh, frozen adversary (``adversary:random:<seed>``, the authors' "w/ chi*" baselines' opponent) does
to cn observations, next to the trained chi* of the paper-RMA3C runs (docs/results/robust/chi): on the
observations of a uniformly random team (100 episodes), u = tanh(chi(o)) per coordinate (the perturbation is
d * u), its mean |u|, the share of saturated coordinates (|u| > 0.99) and its spread (the std of u over states,
averaged over agents and coordinates; near 0 = a constant shift of +-d a policy can learn to undo: the training
diagnostics' ``adversary_saturation`` / ``adversary_spread``). From the repository root:
    python docs/results/authors/random_chi.py"""
from pathlib import Path

import numpy as np
import torch

from rma3c_ray.algorithms.common.perturbers import load_chi_star
from rma3c_ray.envs.mpe import MPETask

CHI = Path(__file__).resolve().parents[1] / "robust" / "chi"


def observations(episodes: int = 100, seed: int = 2000) -> torch.Tensor:
    env, rng, seen = MPETask("cn", reward_mode="paper", max_cycles=25), np.random.default_rng(0), []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        for _ in range(25):
            seen.append(torch.tensor(np.stack([obs[a] for a in env.agents]))[:, None, :])
            act = rng.dirichlet(np.ones(5), size=3).astype(np.float32)
            obs, *_ = env.step({a: act[i] for i, a in enumerate(env.agents)})
    return torch.cat(seen, 1)


obs = observations()
info = {"obs_dims": [obs.shape[-1]] * obs.shape[0]}
print("| adversary | mean abs(u) | saturated (abs(u) > 0.99) | spread (std of u over states) |")
print("|---|---|---|---|")
sources = [(f"random:{s}", f"random:{s}") for s in range(5)]
sources += [(f"trained chi*, paper RMA3C seed {s}", str(CHI / f"paper.rma3c-cn-s{s}-none-d1")) for s in range(5)]
for label, source in sources:
    with torch.no_grad():
        u = torch.tanh(load_chi_star(source, info, d=1.0).adversary(obs))
    print(f"| {label} | {u.abs().mean():.3f} | {(u.abs() > 0.99).float().mean():.3f} | "
          f"{u.std(dim=1).mean():.3f} |")

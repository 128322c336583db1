"""The baselines' fixed training perturbation ("w/ N", "w/ chi*") of a config, as the torch perturber. The same
perturber acts in the env runners (what the actor acts on) and in the learner (target actions and the
policy-gradient input, as the authors do for w/ N)."""

from __future__ import annotations

from rma3c_ray.algorithms.core.nets import StackedMLP
from rma3c_ray.perturbation.chi_star import load_adversaries
from rma3c_ray.perturbation.spec import parse_perturb
from rma3c_ray.perturbation.torch_perturber import FixedPerturber


def build_perturber(config, nets, device="cpu") -> FixedPerturber | None:
    """The training perturbation a config asks for (``train_perturb``), or None (none / RMA3C's own chi)."""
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
    adv = StackedMLP(len(info["obs_dims"]), obs_max, obs_max, tuple(meta["settings"]["hidden"]), in_dims=info["obs_dims"],
                     out_dims=info["obs_dims"])
    adv.load_state_dict(blob["state_dict"])
    return FixedPerturber("adversary", config.d, mask, adversary=adv).to(device)

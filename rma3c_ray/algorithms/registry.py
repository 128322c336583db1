"""The algorithm registry. Capabilities are declared once here; tests parametrize over ALGORITHMS, so a new
algorithm is covered by every registry test as soon as it is registered. Training, evaluation and sweep
expansion read these flags and hooks instead of testing algorithm names.

Configs are named by path and imported on first use: ``rma3c-ray --help`` lists the algorithms without
loading Ray."""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from rma3c_ray.errors import UserError


@dataclass(frozen=True)
class AlgoSpec:
    name: str
    config_path: str  # "module:ConfigClass"
    on_policy: bool = False  # learns from its own fresh samples (no replay buffer)
    centralized_critic: bool = True
    has_adversary: bool = False  # trains its own state adversary (then its adversary is chi*)
    cooperative_only: bool = False  # refuses competitive tasks (skipped there by sweeps)
    # why the best-response test (an RMA3C adversary trained against the frozen actors) does not apply to this
    # algorithm's policies; "" when it does
    no_best_response: str = ""
    # the per-state attacks of ``evaluate --perturb`` its policies support (``perturbation.attacks``): the critic
    # attack needs the centralized Q of the MADDPG family
    attacks: tuple = ("random-vertex", "mad", "critic")
    # the exported policy as a pure-torch function (the MLflow model runs it): "module:Class", built from the
    # ``load_policy`` blob; the MADDPG family's joint actors unless the algorithm says otherwise
    inference_path: str = "rma3c_ray.algorithms.maddpg.inference:JointPolicy"
    # the learner precisions its config's ``precision`` setting takes (bf16: ``JointNets.set_precision``); an
    # algorithm with fp32 alone has no such setting
    precisions: tuple = ("fp32", "bf16")
    # Optuna search space (``rma3c-ray tune``): (setting, "log" | "float" | "int" | "choice", low or choices, high)
    search_space: tuple = ()

    def config_class(self):
        mod, cls = self.config_path.split(":")
        return getattr(importlib.import_module(mod), cls)

    def make_config(self):
        return self.config_class()()

    def algo_class(self):
        """The RLlib Algorithm the config builds (``common.family.FamilyAlgorithm``)."""
        return self.config_class().default_algo()

    def policy_runner(self, policy: dict, perturb: str = "none", *, seed: int = 0, d: float | None = None,
                      num_envs: int = 8, **kw):
        """The algorithm's PolicyRunner (``common.family``) for an exported policy (``load_policy``'s blob);
        ``kw``: threat, attack (``orchestration.evaluation.policy_runner``)."""
        if perturb in ("random-vertex", "mad", "critic") and perturb not in self.attacks:
            raise UserError(f"the {perturb} attack is not available for {self.name.upper()} policies (its attacks: "
                            f"{', '.join(self.attacks)})")
        return self.algo_class().policy_runner(policy, perturb, seed=seed, d=d, num_envs=num_envs, **kw)

    def inference_policy(self, policy: dict):
        """The exported policy (``load_policy``'s blob) as torch functions: ``action_probs(obs list)`` and, with
        ``has_adversary``, ``perturbed(obs list, d)``; ``agents``, ``obs_dims``, ``act_dim``, ``d``."""
        mod, cls = self.inference_path.split(":")
        return getattr(importlib.import_module(mod), cls)(policy)


_DDPG_SPACE = (("actor_lr", "log", 1e-3, 3e-2), ("critic_lr", "log", 1e-3, 3e-2), ("tau", "log", 3e-3, 3e-2),
               ("train_batch_size_per_learner", "choice", (256, 512, 1024), None))
ALGORITHMS: dict[str, AlgoSpec] = {
    "maddpg": AlgoSpec("maddpg", "rma3c_ray.algorithms.maddpg.config:MADDPGConfig", search_space=_DDPG_SPACE),
    "m3ddpg": AlgoSpec("m3ddpg", "rma3c_ray.algorithms.m3ddpg.m3ddpg:M3DDPGConfig",
                       search_space=_DDPG_SPACE + (("adv_eps", "log", 1e-4, 1e-2),)),
    "rma3c": AlgoSpec("rma3c", "rma3c_ray.algorithms.rma3c.config:RMA3CConfig", has_adversary=True,
                      search_space=_DDPG_SPACE + (("adversary_lr", "log", 1e-4, 1e-2), ("gda_steps", "int", 1, 20))),
    "mappo": AlgoSpec("mappo", "rma3c_ray.algorithms.mappo.config:MAPPOConfig", on_policy=True,
                      cooperative_only=True, precisions=("fp32",),
                      no_best_response="its shared discrete actor does not fit the RMA3C adversary trainer",
                      attacks=("random-vertex", "mad"),
                      inference_path="rma3c_ray.algorithms.mappo.inference:SharedPolicy",
                      search_space=(("actor_lr", "log", 1e-4, 3e-3), ("critic_lr", "log", 1e-4, 3e-3),
                                    ("entropy_coeff", "log", 1e-3, 5e-2), ("clip_param", "float", 0.1, 0.3))),
}


def get_algorithm(name: str) -> AlgoSpec:
    try:
        return ALGORITHMS[name]
    except (KeyError, TypeError):
        raise UserError(f"unknown algorithm {name!r}; choose one of: {', '.join(ALGORITHMS)}") from None

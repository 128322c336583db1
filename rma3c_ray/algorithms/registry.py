"""The algorithm registry. Capabilities are declared once here; tests parametrize over ALGORITHMS, so a new
algorithm is covered by every registry test as soon as it is registered."""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from rma3c_ray.errors import UserError


@dataclass(frozen=True)
class AlgoSpec:
    name: str
    config_path: str  # "module:ConfigClass"
    on_policy: bool = False
    centralized_critic: bool = True
    has_adversary: bool = False
    cooperative_only: bool = False
    # Optuna search space (``rma3c-ray tune``): (setting, "log" | "float" | "int" | "choice", low or choices, high)
    search_space: tuple = ()

    def config_class(self):
        mod, cls = self.config_path.split(":")
        return getattr(importlib.import_module(mod), cls)

    def make_config(self):
        return self.config_class()()


_DDPG_SPACE = (("actor_lr", "log", 1e-3, 3e-2), ("critic_lr", "log", 1e-3, 3e-2), ("tau", "log", 3e-3, 3e-2),
               ("train_batch_size_per_learner", "choice", (256, 512, 1024), None))
ALGORITHMS: dict[str, AlgoSpec] = {
    "maddpg": AlgoSpec("maddpg", "rma3c_ray.algorithms.maddpg.config:MADDPGConfig", search_space=_DDPG_SPACE),
    "m3ddpg": AlgoSpec("m3ddpg", "rma3c_ray.algorithms.m3ddpg.m3ddpg:M3DDPGConfig",
                       search_space=_DDPG_SPACE + (("adv_eps", "log", 1e-4, 1e-2),)),
    "rma3c": AlgoSpec("rma3c", "rma3c_ray.algorithms.rma3c.config:RMA3CConfig", has_adversary=True,
                      search_space=_DDPG_SPACE + (("adversary_lr", "log", 1e-4, 1e-2), ("gda_steps", "int", 1, 20))),
    "mappo": AlgoSpec("mappo", "rma3c_ray.algorithms.mappo.config:MAPPOConfig", on_policy=True,
                      cooperative_only=True,
                      search_space=(("actor_lr", "log", 1e-4, 3e-3), ("critic_lr", "log", 1e-4, 3e-3),
                                    ("entropy_coeff", "log", 1e-3, 5e-2), ("clip_param", "float", 0.1, 0.3))),
}


def get_algorithm(name: str) -> AlgoSpec:
    try:
        return ALGORITHMS[name]
    except (KeyError, TypeError):
        raise UserError(f"unknown algorithm {name!r}; choose one of: {', '.join(ALGORITHMS)}") from None

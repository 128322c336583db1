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

    def config_class(self):
        mod, cls = self.config_path.split(":")
        return getattr(importlib.import_module(mod), cls)

    def make_config(self):
        return self.config_class()()


ALGORITHMS: dict[str, AlgoSpec] = {
    "maddpg": AlgoSpec("maddpg", "rma3c_ray.algorithms.maddpg.config:MADDPGConfig"),
    "m3ddpg": AlgoSpec("m3ddpg", "rma3c_ray.algorithms.m3ddpg.m3ddpg:M3DDPGConfig"),
    "rma3c": AlgoSpec("rma3c", "rma3c_ray.algorithms.rma3c.config:RMA3CConfig", has_adversary=True),
    "mappo": AlgoSpec("mappo", "rma3c_ray.algorithms.mappo.config:MAPPOConfig", on_policy=True,
                      cooperative_only=True),
}


def get_algorithm(name: str) -> AlgoSpec:
    try:
        return ALGORITHMS[name]
    except (KeyError, TypeError):
        raise UserError(f"unknown algorithm {name!r}; choose one of: {', '.join(ALGORITHMS)}") from None

"""RMA3C algorithm: MADDPG's training_step; env runners carry the adversaries (the module has them), and
every checkpoint also exports the adversaries (``adversaries.pt``) for baselines trained/tested w/ chi*."""

from __future__ import annotations

from pathlib import Path

from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE

from rma3c_ray.algorithms.common.perturbers import ADVERSARY_FILE, save_adversaries
from rma3c_ray.algorithms.maddpg.maddpg import MADDPG
from rma3c_ray.algorithms.maddpg.module import MODULE_ID
from rma3c_ray.algorithms.rma3c.config import RMA3CConfig


class RMA3C(MADDPG):
    @classmethod
    def get_default_config(cls) -> RMA3CConfig:
        return RMA3CConfig(cls)

    def _save_extras(self, path: Path) -> None:
        state = self.learner_group.get_state(components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE,
                                             inference_only=True)[COMPONENT_LEARNER][COMPONENT_RL_MODULE][MODULE_ID]
        prefix = "nets.adversaries."
        adv = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        info = self.task_info
        save_adversaries(path / ADVERSARY_FILE, adv,
                         {"task": self.config.task, "obs_dims": info["obs_dims"], "hidden": list(self.config.hidden),
                          "d": self.config.d, "iteration": self.iteration})


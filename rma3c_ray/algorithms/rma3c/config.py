"""RMA3C config: MADDPG's, with RMA3C's settings (``settings.RMA3CSettings``: the adversary, GDA and robust
variants' settings, each declared once there, all robust terms off by default so that the paper's RMA3C is what
runs). Only what relates two settings is checked here."""

from __future__ import annotations

from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.rma3c.learner import RMA3CTorchLearner
from rma3c_ray.algorithms.rma3c.settings import RMA3CSettings
from rma3c_ray.errors import UserError


class RMA3CConfig(MADDPGConfig):
    algo_name = "rma3c"
    has_adversary = True
    SETTINGS_CLASS = RMA3CSettings

    def get_default_learner_class(self):
        return RMA3CTorchLearner

    def validate(self) -> None:
        super().validate()
        if self.smooth_pgd_steps and not self.smooth_weight:
            raise UserError("smooth_pgd_steps needs smooth_weight > 0 (it chooses where that term looks)")
        if self.simultaneous_gda and RMA3CSettings.robust_terms(self):  # the rule's own test of "any term on"
            raise UserError("clean_anchor, smooth_weight, saturation_weight and critic_pgd_steps need alternating "
                            "GDA; set simultaneous_gda to false")
        f, E = self.adversary_env_fraction, self.num_envs_per_env_runner
        if abs(f * E - round(f * E)) > 1e-9:
            raise UserError(f"adversary_env_fraction ({f}) x num_envs_per_env_runner ({E}) must be a whole number "
                            f"of env copies, e.g. {', '.join(f'{k / E:g}' for k in range(1, E + 1))}")

    def adversary_envs(self) -> int:
        """How many of an env runner's env copies act under the own adversary (``adversary_env_fraction``)."""
        return int(round(self.adversary_env_fraction * self.num_envs_per_env_runner))

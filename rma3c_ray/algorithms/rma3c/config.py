"""RMA3C config: MADDPG's plus the adversary and GDA settings (paper's hyperparameter table)."""

from __future__ import annotations

from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.rma3c.learner import RMA3CTorchLearner
from rma3c_ray.errors import UserError


class RMA3CConfig(MADDPGConfig):
    """adversary_lr 0.001 (paper table; the authors' code used 0.01: set it to reproduce that, the run's
    params record which), gda_steps 20 (GDA iterations per update round on the same minibatch),
    simultaneous_gda False (alternating actor-then-adversary steps as in the authors' code; True: one
    backward pass serves both players)."""

    algo_name = "rma3c"
    has_adversary = True
    SETTINGS = MADDPGConfig.SETTINGS + ("adversary_lr", "gda_steps", "simultaneous_gda", "train_actors")

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class)
        self.adversary_lr = 0.001
        self.gda_steps = 20
        self.simultaneous_gda = False
        self.train_actors = True

    def get_default_learner_class(self):
        return RMA3CTorchLearner

    def update_kwargs(self) -> dict:
        return {**super().update_kwargs(), "gda_steps": self.gda_steps, "simultaneous_gda": self.simultaneous_gda,
                "train_actors": self.train_actors}

    def validate(self) -> None:
        super().validate()
        if not (isinstance(self.adversary_lr, (int, float)) and self.adversary_lr > 0):
            raise UserError(f"adversary_lr must be > 0 (paper: 0.001), got {self.adversary_lr!r}")
        if not (isinstance(self.gda_steps, int) and self.gda_steps >= 1):
            raise UserError(f"gda_steps must be a positive integer (paper: 20), got {self.gda_steps!r}")

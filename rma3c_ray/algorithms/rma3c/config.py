"""RMA3C config: MADDPG's plus the adversary and GDA settings (paper's hyperparameter table), and the settings of
the robust variants (issue #14), all off by default so that the paper's RMA3C is what runs."""

from __future__ import annotations

from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.rma3c.learner import RMA3CTorchLearner
from rma3c_ray.errors import UserError


class RMA3CConfig(MADDPGConfig):
    """adversary_lr 0.001 (paper table; the authors' code used 0.01: set it to reproduce that, the run's
    params record which), gda_steps 20 (GDA iterations per update round on the same minibatch),
    simultaneous_gda False (alternating actor-then-adversary steps as in the authors' code; True: one
    backward pass serves both players).

    Robust variants (docs/algorithms.md, "Robust variants"; each off by default, any combination allowed):
      clean_anchor 0.0            k in [0, 1]: the actor also maximises Q(o, pi(o)) on the true observation, with
                                  weight k against (1 - k) Q(o, pi(rho)): keeps the clean policy good;
      smooth_weight 0.0           >= 0: ||pi(o) - pi(rho)||^2 in the actor loss (SA-DDPG): a policy that the
                                  adversary cannot move far;
      smooth_pgd_steps 0          >= 0, with smooth_weight: that term's rho is the worst case of the whole ball,
                                  found by this many PGD steps (SA-DDPG's inner max), not the adversary's move;
      saturation_weight 0.0       >= 0: mean chi(o)^2 in the adversary loss: keeps its tanh out of saturation, so
                                  it stays state-dependent instead of freezing into a constant +-d shift;
      adversary_env_fraction 1.0  in (0, 1]: the share of each env runner's env copies that act under the own
                                  adversary (the rest clean): the buffer also holds the states a clean policy visits;
      d_ramp_episodes 0           >= 0: d grows linearly from 0 to its value over the first this many training
                                  episodes (0: full d from the start): the adversary and the actor grow up together.
    """

    algo_name = "rma3c"
    has_adversary = True
    ROBUST_SETTINGS = ("clean_anchor", "smooth_weight", "smooth_pgd_steps", "saturation_weight",
                       "adversary_env_fraction", "d_ramp_episodes")
    SETTINGS = (
        MADDPGConfig.SETTINGS + ("adversary_lr", "gda_steps", "simultaneous_gda", "train_actors") + ROBUST_SETTINGS
    )

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class)
        self.adversary_lr = 0.001
        self.gda_steps = 20
        self.simultaneous_gda = False
        self.train_actors = True
        self.clean_anchor = 0.0
        self.smooth_weight = 0.0
        self.smooth_pgd_steps = 0
        self.saturation_weight = 0.0
        self.adversary_env_fraction = 1.0
        self.d_ramp_episodes = 0

    def get_default_learner_class(self):
        return RMA3CTorchLearner

    def update_kwargs(self) -> dict:
        return {**super().update_kwargs(), "gda_steps": self.gda_steps, "simultaneous_gda": self.simultaneous_gda,
                "train_actors": self.train_actors, "clean_anchor": float(self.clean_anchor),
                "smooth_weight": float(self.smooth_weight), "smooth_pgd_steps": self.smooth_pgd_steps,
                "saturation_weight": float(self.saturation_weight)}

    def validate(self) -> None:
        super().validate()

        def number(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool)

        if not (number(self.adversary_lr) and 0 < self.adversary_lr < float("inf")):
            raise UserError(f"adversary_lr must be a finite number > 0 (paper: 0.001), got {self.adversary_lr!r}")
        for name in ("simultaneous_gda", "train_actors"):
            if not isinstance(getattr(self, name), bool):
                raise UserError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not (isinstance(self.gda_steps, int) and not isinstance(self.gda_steps, bool) and self.gda_steps >= 1):
            raise UserError(f"gda_steps must be a positive integer (paper: 20), got {self.gda_steps!r}")
        if not (number(self.clean_anchor) and 0.0 <= self.clean_anchor <= 1.0):
            raise UserError(
                f"clean_anchor must be a number in [0, 1] (0: the paper's actor), got {self.clean_anchor!r}"
            )
        for name in ("smooth_weight", "saturation_weight"):
            v = getattr(self, name)
            if not (number(v) and 0.0 <= v < float("inf")):
                raise UserError(f"{name} must be a finite number >= 0 (0: off), got {v!r}")
        k = self.smooth_pgd_steps
        if not (isinstance(k, int) and not isinstance(k, bool) and k >= 0):
            raise UserError(f"smooth_pgd_steps must be an integer >= 0 (0: off), got {k!r}")
        if k and not self.smooth_weight:
            raise UserError("smooth_pgd_steps needs smooth_weight > 0 (it chooses where that term looks)")
        if self.simultaneous_gda and (self.clean_anchor or self.smooth_weight or self.saturation_weight):
            raise UserError("clean_anchor, smooth_weight and saturation_weight need alternating GDA; set "
                            "simultaneous_gda to false")
        f, E = self.adversary_env_fraction, self.num_envs_per_env_runner
        if not (number(f) and 0.0 < f <= 1.0):
            raise UserError(f"adversary_env_fraction must be a number in (0, 1], got {f!r}")
        if abs(f * E - round(f * E)) > 1e-9:
            raise UserError(f"adversary_env_fraction ({f}) x num_envs_per_env_runner ({E}) must be a whole number "
                            f"of env copies, e.g. {', '.join(f'{k / E:g}' for k in range(1, E + 1))}")
        r = self.d_ramp_episodes
        if not (isinstance(r, int) and not isinstance(r, bool) and r >= 0):
            raise UserError(f"d_ramp_episodes must be an integer >= 0 (0: no ramp), got {r!r}")

    def adversary_envs(self) -> int:
        """How many of an env runner's env copies act under the own adversary (``adversary_env_fraction``)."""
        return int(round(self.adversary_env_fraction * self.num_envs_per_env_runner))

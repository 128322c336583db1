"""RMA3C's settings: MADDPG's plus the adversary and GDA settings (the paper's hyperparameter table), and the
robust variants' (docs/algorithms.md, "Robust variants"), each off by default so that the paper's RMA3C is what
runs. A new variant's hyperparameter is one field here (its check, default and docstring); the code that reads
it is its only other edit."""

from __future__ import annotations

from dataclasses import dataclass

from rma3c_ray.algorithms.core.settings import Flag, Integer, Real, setting
from rma3c_ray.algorithms.maddpg.settings import MADDPGSettings


@dataclass
class RMA3CSettings(MADDPGSettings):
    adversary_lr: float = setting(0.001, Real(gt=0), "the adversaries' Adam step size (the authors' code used "
                                  "0.01: set it to reproduce that)", "paper: 0.001")
    gda_steps: int = setting(20, Integer(ge=1), "GDA iterations (actor descent, adversary ascent) per update round "
                             "on the same minibatch", "paper: 20")
    simultaneous_gda: bool = setting(False, Flag(), "false: alternating actor-then-adversary steps, as the "
                                     "authors' code; true: one backward pass serves both players (paper eq. (64))")
    # robust variants (docs/algorithms.md, "Robust variants"; any combination allowed)
    clean_anchor: float = setting(0.0, Real(ge=0, le=1), "k: the actor also maximises Q(o, pi(o)) on the true "
                                  "observation, weight k against (1 - k) Q(o, pi(rho))", "0: the paper's actor")
    smooth_weight: float = setting(0.0, Real(ge=0), "||pi(o) - pi(rho)||^2 in the actor loss (SA-DDPG): a policy "
                                   "the adversary cannot move far", "0: off")
    smooth_pgd_steps: int = setting(0, Integer(ge=0), "with smooth_weight: that term's rho is the worst case of the "
                                    "whole ball, found by this many PGD steps (SA-DDPG's inner max)", "0: off")
    smooth_pgd_step: float = setting(2.5, Real(gt=0), "the smoothness PGD's step size, in units of d / "
                                     "smooth_pgd_steps (Madry et al.'s 2.5: the walk can cross the ball)",
                                     "SA-DDPG: 2.5")
    critic_pgd_steps: int = setting(0, Integer(ge=0), "the actor's attacked term plays rho = the worst case of the "
                                    "ball for its own critic, this many PGD steps from the adversary's move that "
                                    "lower Q_i(o, pi_i(rho_i), a_-i) (the test suite's critic attack, in training)",
                                    "0: the adversary's move")
    saturation_weight: float = setting(0.0, Real(ge=0), "mean chi(o)^2 in the adversary loss: keeps its tanh out "
                                       "of saturation, so it stays state-dependent", "0: off")
    adversary_env_fraction: float = setting(1.0, Real(gt=0, le=1), "the share of each env runner's env copies that "
                                            "act under the own adversary (the rest clean)")
    d_ramp_episodes: int = setting(0, Integer(ge=0), "d grows linearly from 0 to its value over the first this "
                                   "many training episodes", "0: no ramp")

    def robust_terms(self) -> bool:
        """Whether any robust loss term is on (the rule then needs alternating GDA)."""
        return bool(self.clean_anchor or self.smooth_weight or self.saturation_weight or self.critic_pgd_steps)

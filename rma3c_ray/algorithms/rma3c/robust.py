"""The robust variants of RMA3C's update rule (issue #14): RMA3C's alternating GDA iteration with extra loss terms.

At the paper's budget d = 1 on cn, the max-min objective alone gives an actor that ignores its observations
(adversary lr 0.001) or an adversary saturated into a constant shift (lr 0.01) (README, "RMA3C at the paper's
d = 1"). The terms below are the single-agent remedies of SA-DRL (Zhang et al., NeurIPS 2020), each a weight of
the RMA3C config that is 0 by default; any weight > 0 makes the learner run this rule instead of
``RMA3CUpdate`` (``RMA3CTorchLearner.rule_class``), so the paper's RMA3C runs its own rule untouched:
  * ``clean_anchor`` k: the actor also maximises Q on the TRUE observation (``anchored_actor_loss``);
  * ``smooth_weight``: ||pi(o) - pi(rho)||^2 in the actor loss (``smoothness_penalty``), with
    ``smooth_pgd_steps`` rho the worst case of the ball instead of the adversary's move (``worst_smoothness_obs``);
  * ``saturation_weight``: mean chi(o)^2 in the adversary loss (``saturation_penalty``).
The pure losses are in ``core/losses.py``, the steps in ``core/update.py`` (``robust_actor_step``,
``penalised_adversary_step``). The other two variants are not losses: ``adversary_env_fraction`` (env copies
acting under the own adversary, ``common.env_runner``) and ``d_ramp_episodes`` (``rma3c.rma3c.RMA3C``).
"""

from __future__ import annotations

import torch

from rma3c_ray.algorithms.core.nets import JointNets
from rma3c_ray.algorithms.core.update import (Metrics, OwnActionCritic, Perturber, PreparedBatch,
                                              penalised_adversary_step, robust_actor_step)
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate

ROBUST_WEIGHTS = ("clean_anchor", "smooth_weight", "saturation_weight")  # UpdateConfig fields this rule reads


class RobustRMA3CUpdate(RMA3CUpdate):
    """RMA3C with the robust loss terms; alternating GDA only (the simultaneous step has one shared objective)."""

    def check(self, nets: JointNets, perturber: Perturber | None) -> None:
        super().check(nets, perturber)
        if self.cfg.simultaneous_gda:
            raise ValueError("the robust terms of RMA3C need alternating GDA (simultaneous_gda=False)")

    def actor_gda(self, nets: JointNets, opt, p: PreparedBatch, own: OwnActionCritic, rho: torch.Tensor,
                  generator) -> Metrics:
        if self.cfg.clean_anchor == 0 and self.cfg.smooth_weight == 0:
            return super().actor_gda(nets, opt, p, own, rho, generator)
        return robust_actor_step(nets, opt, p, self.cfg, rho, own, generator)

    def adversary_gda(self, nets: JointNets, opt, p: PreparedBatch, own: OwnActionCritic, rho: torch.Tensor,
                      chi: torch.Tensor, generator) -> Metrics:
        if self.cfg.saturation_weight == 0:
            return super().adversary_gda(nets, opt, p, own, rho, chi, generator)
        return penalised_adversary_step(nets, opt, p, self.cfg, own, generator, chi)

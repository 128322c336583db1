"""RMA3C's update rule: MADDPG's round with the adversaries in it and the GDA loop as its policy phase.

The paper "What is the Solution for State-Adversarial Multi-Agent Reinforcement Learning?" (TMLR 2024),
Section 4.4, Appendix D, Algorithm 1 and eq. (64); docs/algorithms.md, RMA3C.
"""

from __future__ import annotations

from typing import Mapping

import torch

from rma3c_ray.algorithms.core.nets import JointNets, StackedMLP
from rma3c_ray.algorithms.core.update import (Metrics, OwnActionCritic, Perturber, PreparedBatch,
                                              adversary_diagnostics, adversary_step, simultaneous_gda_step)
from rma3c_ray.algorithms.maddpg.update_rule import MADDPGUpdate
from rma3c_ray.algorithms.rma3c.settings import RMA3CSettings
from rma3c_ray.perturbation.torch_perturber import perturb_obs


class RMA3CUpdate(MADDPGUpdate):
    """Each agent i has an adversary chi_i; the policies see rho_i = o_i + d tanh(chi_i(o_i)) (``perturb_obs``).

      1. critic (Algorithm 1, "MGD_Optimizer"): MADDPG's, with a'_j = GS(pi'_j(o'_j + d tanh chi'_j(o'_j)))
         (the target adversaries; overrides ``seen_obs``);
      2. GDA phase (Algorithm 1, "GDA_Optimizer"; overrides ``policy_phase``): ``gda_steps`` iterations on the
         same minibatch, critics frozen, each
           actor descent:      L_pi_i  = -mean Q_i(o, GS(pi_i(rho_i)), a_-i) + logits_reg mean(logits_i^2),
                               adversary frozen;
           adversary ascent:   L_chi_i = +mean Q_i(o, GS(pi_i(o_i + d tanh chi_i(o_i))), a_-i),
                               actor and critic frozen (the gradient flows through them to chi_i);
         alternating (actor, then adversary: the authors' code, the default) or, with ``simultaneous_gda``,
         both at the same point (eq. (64)); with ``train_actors=False`` only the adversary ascends, against
         fixed actors (the best response of Prop. 4.1);
      3. targets: polyak of critics, actors and adversaries.
    """

    name = "rma3c"
    has_adversary = True
    SETTINGS = RMA3CSettings

    def check(self, nets: JointNets, perturber: Perturber | None) -> None:
        if nets.adversaries is None:
            raise ValueError("algorithm 'rma3c' needs JointNets(..., adversary=True)")
        if perturber is not None:
            raise ValueError("rma3c perturbs with its learned adversary; pass perturber=None")

    @torch.no_grad()
    def seen_obs(self, nets: JointNets, obs: torch.Tensor, perturber: Perturber | None,
                 target: bool) -> torch.Tensor:
        """o + d tanh(chi(o)) with the (target) adversary frozen."""
        return nets.perturb(obs, self.cfg.d, target=target, frozen=True)

    def policy_phase(self, nets: JointNets, opts: Mapping, p: PreparedBatch, perturber: Perturber | None,
                     generator) -> list[Metrics]:
        own = OwnActionCritic(nets, p)  # the critics stay frozen for the whole GDA phase
        rows: list[Metrics] = []
        for _ in range(int(self.cfg.gda_steps)):
            rows += self.gda_step(nets, opts, p, own, generator)
        rows.append(adversary_diagnostics(nets, p.obs))
        return rows

    def gda_step(self, nets: JointNets, opts: Mapping, p: PreparedBatch, own: OwnActionCritic,
                 generator) -> list[Metrics]:
        """One GDA iteration: (actor descent, adversary ascent), simultaneous, or the adversary alone."""
        cfg = self.cfg
        if not cfg.train_actors:
            return [adversary_step(nets, opts["adversary"], p, cfg, own, generator)]
        if cfg.simultaneous_gda:
            return [simultaneous_gda_step(nets, opts, p, cfg, own, generator)]
        # The actor step and the adversary step that follows it see the same adversary chi_t, so its forward
        # pass is shared: the actor step gets rho detached (adversary frozen), the adversary step
        # backpropagates through the same graph after the actor's update (identical values).
        chi = nets.adversaries(p.obs_in)
        rho = perturb_obs(p.obs, chi, cfg.d, nets.budget)
        return [self.actor_gda(nets, opts["actor"], p, own, rho.detach(), generator),
                self.adversary_gda(nets, opts["adversary"], p, own, rho, chi, generator)]

    # ---- hooks of the alternating GDA iteration (the robust variants override them: ``robust.py``) ----------
    def actor_gda(self, nets: JointNets, opt, p: PreparedBatch, own: OwnActionCritic, rho: torch.Tensor,
                  generator) -> Metrics:
        """The actor's descent step on rho (detached): the paper's actor loss."""
        return self.actor_update(nets, opt, p, None, generator, own=own, o_pi=rho)

    def adversary_gda(self, nets: JointNets, opt, p: PreparedBatch, own: OwnActionCritic, rho: torch.Tensor,
                      chi: torch.Tensor, generator) -> Metrics:
        """The adversary's ascent step; rho = o + d tanh(chi) with chi = chi(o) live (its graph is reused)."""
        return adversary_step(nets, opt, p, self.cfg, own, generator, rho=rho)

    def target_pairs(self, nets: JointNets) -> list[tuple[StackedMLP, StackedMLP]]:
        return super().target_pairs(nets) + [(nets.target_adversaries, nets.adversaries)]

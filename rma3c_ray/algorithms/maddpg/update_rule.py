"""MADDPG's update rule: one learner round, the base of the family's rules (M3DDPG and RMA3C subclass it).

Lowe et al., "Multi-Agent Actor-Critic for Mixed Cooperative-Competitive Environments" (NeurIPS 2017), as in
openai/maddpg; equations as numbered in the paper "What is the Solution for State-Adversarial Multi-Agent
Reinforcement Learning?" (TMLR 2024), appendix "MADDPG" (docs/algorithms.md, MADDPG). Pure torch: the steps
and losses are in ``algorithms/core``; the learner (``learner.py``) owns optimizers and devices.
"""

from __future__ import annotations

from typing import Mapping

import torch

from rma3c_ray.algorithms.core.nets import JointNets, StackedMLP
from rma3c_ray.algorithms.core.update import (Metrics, OwnActionCritic, Perturber, PreparedBatch, UpdateConfig,
                                              actor_step, critic_step, mean_metrics, next_joint_action, polyak_pairs,
                                              prepare_batch)


class MADDPGUpdate:
    """One round = critic step, one actor step, polyak, every agent at once:

      1. critic (eq. (62)):  y_i = r_i + gamma (1 - done) Q'_i(o', a'),  a'_j = GS(pi'_j(seen(o'_j))),
                             loss_i = mean (y_i - Q_i(o, a))^2, a the buffer's joint action;
      2. actor (eq. (61) + openai/maddpg's logits regulariser):
                             loss_i = -mean Q_i(o, a_i = GS(pi_i(seen(o_i))), a_-i from the buffer)
                                      + logits_reg * mean(logits_i^2),  critic frozen;
      3. targets (Algorithm 1, last line):  theta' <- (1 - tau) theta' + tau theta.

    GS is the soft Gumbel-softmax sample. seen(o) is what the policies see: o, or a baseline's fixed
    training perturbation ("w/ N", "w/ chi*": the ``perturber``); like the authors, the perturbed observation
    feeds the target actions and the policy-gradient input, and the critics always see the true observations.

    A variant is a subclass that overrides one hook: ``seen_obs`` (what the policies see),
    ``target_joint_action`` (the joint action of the critic target), ``actor_value`` (the value the actor
    maximises), ``policy_phase`` (everything between the critic step and polyak), ``target_pairs``.
    """

    name = "maddpg"        # the algorithm this rule implements (the registry's name)
    has_adversary = False  # True: the nets must carry adversaries (JointNets(..., adversary=True))
    SETTINGS: type[UpdateConfig] = UpdateConfig  # the settings dataclass this rule reads (a variant's: its own)

    def __init__(self, cfg: UpdateConfig | None = None, **settings):
        """``cfg``: an instance of ``SETTINGS`` (or a subclass: an algorithm's whole settings); else made from
        ``settings`` by name."""
        self.cfg = cfg if cfg is not None else self.SETTINGS(**settings)
        if not isinstance(self.cfg, self.SETTINGS):
            raise TypeError(f"{type(self).__name__} reads {self.SETTINGS.__name__}, got {type(self.cfg).__name__}")

    def round(self, nets: JointNets, opts: Mapping, batch, perturber: Perturber | None = None,
              generator: torch.Generator | None = None) -> dict[str, float]:
        """One learner round on ``batch`` (a dict, see ``prepare_batch``, or a PreparedBatch). opts:
        {"critic": ..., "actor": ...[, "adversary": ...]} (``core.update.make_optimizers``). Returns each
        metric averaged over the steps that produced it."""
        self.check(nets, perturber)
        p = prepare_batch(nets, batch)
        rows = [self.critic_phase(nets, opts["critic"], p, perturber, generator)]
        rows += self.policy_phase(nets, opts, p, perturber, generator)
        polyak_pairs(self.target_pairs(nets), self.cfg.tau)
        return mean_metrics(rows)

    def check(self, nets: JointNets, perturber: Perturber | None) -> None:
        """Refuse nets or a perturber this rule cannot use (before any step)."""

    # ---- hooks -------------------------------------------------------------------------------------------
    @torch.no_grad()
    def seen_obs(self, nets: JointNets, obs: torch.Tensor, perturber: Perturber | None,
                 target: bool) -> torch.Tensor:
        """The observation the (target) actors see: the fixed perturbation, or the true one."""
        return obs if perturber is None else perturber(nets, obs, target)

    def target_joint_action(self, nets: JointNets, p: PreparedBatch, joint: torch.Tensor) -> torch.Tensor:
        """The joint action (n_critics, B, n, A) at which Q'_i is evaluated in the critic target."""
        return joint

    def actor_value(self, nets: JointNets, p: PreparedBatch, a: torch.Tensor,
                    own: OwnActionCritic | None = None) -> torch.Tensor:
        """mean_b Q_i(o, a_i, a_-i from the buffer) of agent i's fresh action a (n, B, A), critic frozen."""
        return (own or OwnActionCritic(nets, p)).batch_mean(a)

    def policy_phase(self, nets: JointNets, opts: Mapping, p: PreparedBatch, perturber: Perturber | None,
                     generator) -> list[Metrics]:
        """One actor step (none when the actors are frozen: ``train_actors=False``)."""
        if not self.cfg.train_actors:
            return []
        return [self.actor_update(nets, opts["actor"], p, perturber, generator)]

    def target_pairs(self, nets: JointNets) -> list[tuple[StackedMLP, StackedMLP]]:
        """(target, online) networks that polyak averaging moves."""
        pairs = [(nets.target_critics, nets.critics)]
        if self.cfg.train_actors:
            pairs.append((nets.target_actors, nets.actors))
        return pairs

    # ---- the steps, with the hooks filled in -------------------------------------------------------------
    def critic_phase(self, nets: JointNets, opt, p: PreparedBatch, perturber: Perturber | None,
                     generator) -> Metrics:
        with torch.no_grad():
            seen_next = self.seen_obs(nets, p.next_obs, perturber, target=True)
            joint = self.target_joint_action(nets, p, next_joint_action(nets, seen_next, generator))
        return critic_step(nets, opt, p, self.cfg, joint)

    def actor_update(self, nets: JointNets, opt, p: PreparedBatch, perturber: Perturber | None, generator,
                     own: OwnActionCritic | None = None, o_pi: torch.Tensor | None = None) -> Metrics:
        """One actor step; ``o_pi``: what the actors see, if already computed (else ``seen_obs``)."""
        if o_pi is None:
            o_pi = self.seen_obs(nets, p.obs, perturber, target=False)
        return actor_step(nets, opt, p, self.cfg, o_pi, lambda a: self.actor_value(nets, p, a, own), generator)

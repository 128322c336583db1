"""The robust variants of RMA3C's update rule (issue #14): RMA3C's alternating GDA iteration with extra loss terms.

At the paper's budget d = 1 on cn, the max-min objective alone gives an actor that ignores its observations
(adversary lr 0.001) or an adversary saturated into a constant shift (lr 0.01) (docs/results/README.md,
"RMA3C at the paper's d = 1"). The terms below are the single-agent remedies of SA-DRL (Zhang et al., NeurIPS
2020), each a weight of RMA3C's settings (``settings.RMA3CSettings``) that is 0 by default. RMA3C's learner always
runs this rule; each hook below is the one place that decides whether its term is on, and with every weight 0
each falls through to ``RMA3CUpdate``'s step, so the paper's RMA3C runs bit for bit (a test checks it):
  * ``clean_anchor`` k: the actor also maximises Q on the TRUE observation (``anchored_actor_loss``);
  * ``smooth_weight``: ||pi(o) - pi(rho)||^2 in the actor loss (``smoothness_penalty``), with
    ``smooth_pgd_steps`` rho the worst case of the ball instead of the adversary's move (``worst_smoothness_obs``);
  * ``saturation_weight``: mean chi(o)^2 in the adversary loss (``saturation_penalty``);
  * ``critic_pgd_steps``: the actor's attacked term plays the worst case of the ball for its own critic instead of
    the adversary's move (``worst_critic_obs``): in the budget screen the PGD on the policy's critic was the worst
    attack on the paper's RMA3C at every budget, 6 to 100 below its learned adversary's best response
    (docs/results/budget_screen, seed 0), so the adversary it trains against leaves the strongest perturbations unseen.
The pure losses are in ``core/losses.py``; the steps that compose them are below (``robust_actor_step``,
``worst_smoothness_obs``, ``penalised_adversary_step``), on the generic pieces of ``core/update.py``. The other two
variants are not losses: ``adversary_env_fraction`` (env copies acting under the own adversary, ``common.env_runner``)
and ``d_ramp_episodes`` (``rma3c.rma3c.RMA3C``).
"""

from __future__ import annotations

import torch

from rma3c_ray.algorithms.core.losses import (actor_loss, adversary_loss, anchored_actor_loss, gumbel_softmax,
                                              linf_pgd_step, saturation_penalty, smoothness_penalty)
from rma3c_ray.algorithms.core.nets import JointNets
from rma3c_ray.algorithms.core.update import (Metrics, OwnActionCritic, Perturber, PreparedBatch, clip_and_step,
                                              gumbel_noise, zero_grad)
from rma3c_ray.algorithms.rma3c.settings import RMA3CSettings
from rma3c_ray.algorithms.rma3c.update_rule import RMA3CUpdate
from rma3c_ray.perturbation.torch_perturber import perturb_obs


class RobustRMA3CUpdate(RMA3CUpdate):
    """RMA3C with the robust loss terms; alternating GDA only (the simultaneous step has one shared objective)."""

    def check(self, nets: JointNets, perturber: Perturber | None) -> None:
        super().check(nets, perturber)
        if self.cfg.simultaneous_gda and self.cfg.robust_terms():
            raise ValueError("the robust terms of RMA3C need alternating GDA (simultaneous_gda=False)")

    def actor_gda(self, nets: JointNets, opt, p: PreparedBatch, own: OwnActionCritic, rho: torch.Tensor,
                  generator) -> Metrics:
        if int(self.cfg.critic_pgd_steps) > 0:
            rho = worst_critic_obs(nets, own, p.obs, rho, self.cfg.d, int(self.cfg.critic_pgd_steps))
        if self.cfg.clean_anchor == 0 and self.cfg.smooth_weight == 0:
            return super().actor_gda(nets, opt, p, own, rho, generator)
        return robust_actor_step(nets, opt, p, self.cfg, rho, own, generator)

    def adversary_gda(self, nets: JointNets, opt, p: PreparedBatch, own: OwnActionCritic, rho: torch.Tensor,
                      chi: torch.Tensor, generator) -> Metrics:
        if self.cfg.saturation_weight == 0:
            return super().adversary_gda(nets, opt, p, own, rho, chi, generator)
        return penalised_adversary_step(nets, opt, p, self.cfg, own, generator, chi)


def robust_actor_step(nets: JointNets, opt, p: PreparedBatch, cfg: RMA3CSettings, rho: torch.Tensor,
                      own: OwnActionCritic, generator) -> Metrics:
    """One step of every actor with the robust terms of RMA3C's variants (rho: the adversary's perturbed
    observation, no gradient into it):
        (1 - k) L(Q(o, GS(pi(rho)))) + k L(Q(o, GS(pi(o)))) + w_s mean_b ||softmax pi(o) - softmax pi(rho_s)||^2,
    L the paper's actor loss (``anchored_actor_loss``, ``smoothness_penalty``; k = ``clean_anchor``, w_s =
    ``smooth_weight``); rho_s = rho, or with ``smooth_pgd_steps`` the worst case of the ball around o
    (``worst_smoothness_obs``). The Gumbel draws: rho's first (as ``actor_step``), then o's (only when k > 0)."""
    k, w_s = float(cfg.clean_anchor), float(cfg.smooth_weight)
    logits_r = nets.actors(rho)
    q_r = own.batch_mean(gumbel_softmax(logits_r, gumbel_noise(nets, rho.shape[1], generator)))
    logits_c = nets.actors(p.obs_in) if (k > 0 or w_s > 0) else None
    out: Metrics = {}
    if k > 0:
        q_c = own.batch_mean(gumbel_softmax(logits_c, gumbel_noise(nets, rho.shape[1], generator)))
        loss = anchored_actor_loss(q_r, q_c, logits_r, logits_c, k, cfg.logits_reg)
        out["actor_clean_q_mean"] = q_c.detach().mean()
    else:
        loss = actor_loss(q_r, logits_r, cfg.logits_reg)
    if w_s > 0:
        logits_s = logits_r
        if int(cfg.smooth_pgd_steps) > 0:
            logits_s = nets.actors(worst_smoothness_obs(nets, p.obs, rho, cfg.d, int(cfg.smooth_pgd_steps),
                                                      logits_c.detach(), step_scale=float(cfg.smooth_pgd_step)))
        smooth = smoothness_penalty(logits_c, logits_s)
        loss = loss + w_s * smooth
        out["actor_smoothness"] = smooth.detach().mean()
    zero_grad(nets.actors)
    loss.sum().backward()
    clip_and_step(opt, nets.actors, cfg)
    return {"actor_loss": loss.detach().mean(), "actor_q_mean": q_r.detach().mean(), **out}


def worst_smoothness_obs(nets: JointNets, obs: torch.Tensor, rho: torch.Tensor, d: float, steps: int,
                         logits_clean: torch.Tensor | None = None, step_scale: float = 2.5) -> torch.Tensor:
    """SA-DDPG's inner maximisation (Zhang et al., NeurIPS 2020): o + delta with delta in the L-inf ball of radius d
    (real coordinates) that moves the actor's action distribution most, max_delta ||softmax pi(o) - softmax pi(o +
    delta)||^2, by ``steps`` steps of ``linf_pgd_step`` of size step_scale d / steps (``smooth_pgd_step``; Madry et
    al.'s 2.5), started from the adversary's own move rho - o. The learned adversary optimises Q, not this distance,
    and may have collapsed: smoothness against it alone leaves the rest of the ball unguarded. Actors frozen (no
    parameter gradient); the result carries no graph. ``logits_clean``: pi(o) if the caller has it (the actor step
    does), else computed here."""
    mask = nets.budget
    with torch.no_grad():
        p_clean = torch.softmax(nets.actors(obs) if logits_clean is None else logits_clean, dim=-1)
    delta = (rho - obs).detach()
    step = step_scale * d / steps
    for _ in range(steps):
        delta.requires_grad_(True)
        dist = (p_clean - torch.softmax(nets.actors(obs + delta, frozen=True), dim=-1)).pow(2).sum()
        (grad,) = torch.autograd.grad(dist, delta)
        delta = linf_pgd_step(delta.detach(), grad, step, d, mask)
    return obs + delta


def worst_critic_obs(nets: JointNets, own: OwnActionCritic, obs: torch.Tensor, rho: torch.Tensor, d: float,
                     steps: int, step_scale: float = 2.5) -> torch.Tensor:
    """The critic attack's inner minimisation, in training: o + delta with delta in the admissible box that lowers
    sum_i Q_i(o, softmax pi_i(o_i + delta_i), a_-i) (``own``: critics frozen, the others' actions from the buffer,
    the true observation as the critic's input), by ``steps`` steps of ``linf_pgd_step`` of size step_scale d /
    steps down the gradient, started from the adversary's move rho - o. Softmax, not Gumbel-softmax: the attack
    aims at the mean action (as ``perturbation.attacks.CriticAttack``). Actors frozen; no graph in the result."""
    mask = nets.budget
    delta = (rho - obs).detach()
    step = step_scale * d / steps
    for _ in range(steps):
        delta.requires_grad_(True)
        q = own(torch.softmax(nets.actors(obs + delta, frozen=True), dim=-1)).sum()
        (grad,) = torch.autograd.grad(q, delta)
        delta = linf_pgd_step(delta.detach(), -grad, step, d, mask)
    return (obs + delta).detach()


def penalised_adversary_step(nets: JointNets, opt, p: PreparedBatch, cfg: RMA3CSettings, own: OwnActionCritic,
                             generator, chi: torch.Tensor) -> Metrics:
    """``adversary_step`` plus the anti-saturation term: loss = mean Q_i(o, GS(pi_i(rho_i)), a_-i) +
    w chi^2 (``saturation_penalty``, w = ``saturation_weight``), chi = chi(o) live, rho built from it."""
    rho = perturb_obs(p.obs, chi, cfg.d, nets.budget)
    a = gumbel_softmax(nets.actors(rho, frozen=True), gumbel_noise(nets, rho.shape[1], generator))
    pen = saturation_penalty(chi, nets.perturbable)
    loss = adversary_loss(own.batch_mean(a)) + float(cfg.saturation_weight) * pen
    zero_grad(nets.adversaries)
    loss.sum().backward()
    clip_and_step(opt, nets.adversaries, cfg)
    return {"adversary_loss": loss.detach().mean(), "adversary_preact_sq": pen.detach().mean()}

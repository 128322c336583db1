"""Pure tensor functions of the MADDPG / M3DDPG / RMA3C updates. Layout convention: agent dimension first.

Equation numbers are those of the paper "What is the Solution for State-Adversarial Multi-Agent Reinforcement
Learning?" (TMLR 2024): appendix "MADDPG", eqs. (61) actor and (62) critic; "GDA", eq. (64); Algorithm 1.
docs/algorithms.md states them in words.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import torch

from rma3c_ray.perturbation.attacks import linf_pgd_step  # noqa: F401  the one PGD step (attacks and SA-DDPG's term)

__all__ = ["gumbel_softmax", "sample_gumbel_softmax", "sample_uniform", "td_target", "critic_loss", "actor_loss",
           "adversary_loss", "replace_own_action", "m3ddpg_shift", "polyak_", "clip_grad_norm_per_agent_",
           "clip_grad_norm_per_tensor_", "anchored_actor_loss", "smoothness_penalty", "saturation_penalty",
           "linf_pgd_step", "UNIFORM_EPS"]

UNIFORM_EPS = 1e-10


def gumbel_softmax(logits: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Soft Gumbel-softmax sample, temperature 1, no straight-through (docs/algorithms.md, Rollouts; openai/maddpg's
    SoftCategoricalPd.sample): softmax(logits - log(-log u)) over the last dim, u ~ U(0, 1) given explicitly."""
    return _softmax_last(logits - torch.log(-torch.log(u)))


def _softmax_last(z: torch.Tensor) -> torch.Tensor:
    """softmax over the last dim. On CPU, torch's softmax over a short contiguous last dim (5 actions) is ~5x
    slower than the same kernel over a strided dim, so it is run on a transposed view (same values)."""
    if z.device.type == "cpu" and z.dim() >= 2 and z.shape[-1] <= 32:
        return torch.softmax(z.transpose(-1, -2), dim=-2).transpose(-1, -2)
    return torch.softmax(z, dim=-1)


def sample_uniform(shape, *, device=None, dtype=None, generator: torch.Generator | None = None) -> torch.Tensor:
    """U(0, 1) clamped to [1e-10, 1 - eps(dtype)] so that log(-log u) is finite (1 - 1e-10 rounds to 1 in
    float32, hence the dtype's own eps at the top)."""
    dtype = dtype or torch.get_default_dtype()
    u = torch.rand(shape, generator=generator, device=device, dtype=dtype)
    return u.clamp_(UNIFORM_EPS, 1.0 - torch.finfo(dtype).eps)


def sample_gumbel_softmax(logits: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """``gumbel_softmax`` with u drawn here (from ``generator`` if given; it must live on logits' device)."""
    u = sample_uniform(logits.shape, device=logits.device, dtype=logits.dtype, generator=generator)
    return gumbel_softmax(logits, u)


def td_target(r: torch.Tensor, done: torch.Tensor, q_next: torch.Tensor, gamma: float) -> torch.Tensor:
    """MADDPG critic target (paper eq. (62); Algorithm 1, "MGD_Optimizer"):
    y = r + gamma * (1 - done) * Q'(x', a'). The paper's equation has no done term; openai/maddpg multiplies by
    (1 - done), which only matters at terminal transitions. Broadcasts; computed without grad."""
    return r + gamma * (1.0 - done) * q_next


def critic_loss(q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bellman loss (paper eq. (62)): per agent E[(y - Q_i(x, a))^2]. q, y: (n, B[, 1]) -> (n,).
    Sum over agents before backward: the agents' parameters are disjoint, so each gets its own gradient."""
    return (q - y).pow(2).flatten(1).mean(dim=1)


def actor_loss(q: torch.Tensor, logits: torch.Tensor, reg: float = 1e-3) -> torch.Tensor:
    """Policy loss whose gradient is paper eq. (61) (the deterministic policy gradient through the
    Gumbel-softmax action) plus openai/maddpg's logits regulariser (Algorithm 1, "GDA_Optimizer", actor step):
    per agent -mean(Q_i) + reg * mean(logits_i^2). q: (n, B[, 1]) or batch means (n, 1, 1); logits: (n, B, A)
    -> (n,)."""
    return -q.flatten(1).mean(dim=1) + reg * logits.pow(2).flatten(1).mean(dim=1)


def adversary_loss(q: torch.Tensor) -> torch.Tensor:
    """Adversary loss (Algorithm 1, "GDA_Optimizer", adversary step; the min over chi of the maximin problem
    (58)): the adversary minimises the agent's value, per agent +mean(Q_i). q: (n, B[, 1]) -> (n,)."""
    return q.flatten(1).mean(dim=1)


# ---- robust variants of RMA3C (issue #14; off by default: with zero weights each reduces to the paper's loss) -----
def anchored_actor_loss(q_pert: torch.Tensor, q_clean: torch.Tensor, logits_pert: torch.Tensor,
                        logits_clean: torch.Tensor, k: float, reg: float = 1e-3) -> torch.Tensor:
    """The clean-anchored actor objective: the paper's actor loss (``actor_loss``) on the perturbed observation
    rho, mixed with the same loss on the true observation o,
        (1 - k) * actor_loss(Q_i(o, pi_i(rho_i)), logits(rho)) + k * actor_loss(Q_i(o, pi_i(o_i)), logits(o)).
    k = 0 is RMA3C's actor (max over pi of the worst case only), k = 1 is MADDPG's; in between the actor keeps
    a reason to act well on what it really sees. q_*: (n, B[, 1]) or (n, 1, 1); logits_*: (n, B, A) -> (n,)."""
    return (1.0 - k) * actor_loss(q_pert, logits_pert, reg) + k * actor_loss(q_clean, logits_clean, reg)


def smoothness_penalty(logits_clean: torch.Tensor, logits_pert: torch.Tensor) -> torch.Tensor:
    """SA-DDPG's smoothness regulariser (Zhang et al., "Robust Deep Reinforcement Learning against Adversarial
    Perturbations on State Observations", NeurIPS 2020) with the action probabilities of the soft policy:
    per agent mean_b || softmax(pi_i(o_b)) - softmax(pi_i(rho_b)) ||_2^2. (n, B, A) twice -> (n,)."""
    diff = torch.softmax(logits_clean, dim=-1) - torch.softmax(logits_pert, dim=-1)
    return diff.pow(2).sum(dim=-1).mean(dim=-1)


def saturation_penalty(chi_out: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The adversary's anti-saturation term: per agent the mean of chi_i(o)^2, the tanh's pre-activation, over
    the batch and the agent's real coordinates (``mask`` (n, 1, obs_max)). Added to the adversary's loss with a
    weight, it keeps |chi| where tanh still has a gradient, so the adversary cannot freeze into a constant +-d
    shift (docs/algorithms.md, "Why d = 1 is hard"). chi_out (n, B, obs_max) -> (n,)."""
    per_coord = chi_out.pow(2) * mask
    # an agent the threat model does not attack has no coordinate to count: 0, not 0/0 (attacked_agents)
    return per_coord.sum(dim=(1, 2)) / (mask.sum(dim=(1, 2)).clamp_min(1) * chi_out.shape[1])


def replace_own_action(buffer_actions: torch.Tensor, new_actions: torch.Tensor) -> torch.Tensor:
    """Joint action seen by critic i in the policy update (paper eq. (61): a_i = mu_i(o_i), a_-i
    from the buffer): buffer_actions (B, n, A), new_actions (n, B, A) -> (n, B, n, A) with
    out[i, :, j] = new_actions[i] if j == i else buffer_actions[:, j]. Built with a fixed identity mask."""
    n = new_actions.shape[0]
    eye = torch.eye(n, device=new_actions.device, dtype=torch.bool).view(n, 1, n, 1)
    return torch.where(eye, new_actions.unsqueeze(2), buffer_actions.unsqueeze(0))


def m3ddpg_shift(actions: torch.Tensor, grad: torch.Tensor, rate: torch.Tensor) -> torch.Tensor:
    """M3DDPG's one linearised worst-case step (Li et al., "Robust Multi-Agent Reinforcement Learning
    via Minimax Deep Deterministic Policy Gradient", AAAI 2019; paper appendix "MADDPG": a_-i = argmin Q_i,
    approximated by one normalised gradient step):
    a_j <- a_j + rate[i, j] * g_ij / max(||g_ij||_2, 1e-12), g_ij = d(-Q_i)/d a_j (per sample, norm over the
    action dim). actions, grad: (n, B, n, A); rate (n, n) with rate[i, i] = 0 (agent i's own action stays).
    The caller passes a detached ``grad`` (the shift direction is a constant, tf.stop_gradient in their code).
    Note: TF's l2_normalize clamps the squared norm at 1e-12 (i.e. the norm at 1e-6); we clamp the norm itself
    at 1e-12 as specified; they differ only for gradients of norm < 1e-6."""
    norm = torch.linalg.vector_norm(grad, dim=-1, keepdim=True).clamp_min(1e-12)
    n = rate.shape[0]
    return actions + rate.to(actions.dtype).view(n, 1, n, 1) * (grad / norm)


@torch.no_grad()
def polyak_(target_params: Sequence[torch.Tensor], source_params: Sequence[torch.Tensor], tau: float) -> None:
    """Soft target update (paper Algorithm 1, last line): theta' <- (1 - tau) theta' + tau theta."""
    target_params, source_params = list(target_params), list(source_params)
    torch._foreach_mul_(target_params, 1.0 - tau)
    torch._foreach_add_(target_params, source_params, alpha=tau)


@torch.no_grad()
def clip_grad_norm_per_agent_(params: Iterable[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Per-agent ``torch.nn.utils.clip_grad_norm_`` for stacked parameters (first dim = agent): agent i's total
    L2 gradient norm over all given params is computed on its slices only, and its slices are scaled by
    min(1, max_norm / (norm_i + 1e-6)), exactly what clip_grad_norm_ does on agent i's own parameters.
    Returns the per-agent norms before clipping (n,). Paper Table 3: grad-norm clip 0.5. (openai/maddpg clips
    each variable separately with tf.clip_by_norm; we clip each agent's network as a whole, as specified.)"""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    # the norm of the per-tensor norms, as clip_grad_norm_ computes it; one foreach multiply scales them all
    per_tensor = torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads])  # (k, n)
    norms = torch.linalg.vector_norm(per_tensor, dim=0)
    coef = (max_norm / (norms + 1e-6)).clamp_(max=1.0)
    _scale_per_agent_(grads, [coef] * len(grads))
    return norms


def _scale_per_agent_(grads: list[torch.Tensor], coefs: Sequence[torch.Tensor]) -> None:
    """grads[j] *= coefs[j][i] on agent slice i; coefs[j]: (n,). One foreach call for same-rank tensors."""
    ranks = {g.dim() for g in grads}
    if len(ranks) == 1:
        shape = (-1, *([1] * (grads[0].dim() - 1)))
        torch._foreach_mul_(grads, [c.view(shape).to(grads[0].dtype) for c in coefs])
    else:
        for g, c in zip(grads, coefs):
            g.mul_(c.view(-1, *([1] * (g.dim() - 1))).to(g.dtype))


@torch.no_grad()
def clip_grad_norm_per_tensor_(params: Iterable[torch.Tensor], max_norm: float) -> torch.Tensor:
    """openai/maddpg's clipping (``U.minimize_and_clip``: ``tf.clip_by_norm`` on each variable's gradient), which
    the authors' RMA3C code inherits: agent i's slice of every weight and bias tensor is clipped on its own,
    g <- g * max_norm / max(||g||_2, max_norm). Returns the norms before clipping, (n_tensors, n)."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    norms = torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads])  # (n_tensors, n)
    coef = max_norm / norms.clamp(min=max_norm)
    _scale_per_agent_(grads, list(coef.unbind(0)))
    return norms

"""M3DDPG's update rule: MADDPG's round with the minimax shift of the joint action.

Li et al., "Robust Multi-Agent Reinforcement Learning via Minimax Deep Deterministic Policy Gradient"
(AAAI 2019), as summarised in the appendix "MADDPG" (last paragraph) of the paper "What is the Solution for
State-Adversarial Multi-Agent Reinforcement Learning?" (TMLR 2024); docs/algorithms.md, M3DDPG.
"""

from __future__ import annotations

import torch

from rma3c_ray.algorithms.core.losses import m3ddpg_shift, replace_own_action
from rma3c_ray.algorithms.core.nets import JointNets, StackedMLP
from rma3c_ray.algorithms.core.update import OwnActionCritic, PreparedBatch
from rma3c_ray.algorithms.m3ddpg.settings import M3DDPGSettings
from rma3c_ray.algorithms.maddpg.update_rule import MADDPGUpdate


class M3DDPGUpdate(MADDPGUpdate):
    """Every other agent is an adversary in action space, a_j = argmin Q_i (j != i), approximated by one
    normalised gradient step from the current actions, the step direction held constant (``m3ddpg_shift``):

        a_j <- a_j + eps_ij * grad_{a_j}(-Q_i) / ||grad_{a_j}(-Q_i)||_2,   j != i, eps_ii = 0.

      * critic target (overrides ``target_joint_action``): the target actions a' shifted along Q'_i,
        eps_ij = adv_eps for every other agent;
      * actor loss (overrides ``actor_value``): a_i fresh, a_-i from the buffer and shifted along Q_i,
        eps_ij = adv_eps_s for teammates, adv_eps for opponents (Li et al.'s p_train). The actor maximises the
        SHIFTED Q, as M3DDPG's objective says (the authors' code computes it and then uses the plain Q).
    """

    name = "m3ddpg"
    SETTINGS = M3DDPGSettings

    def critic_rate(self, n: int, device=None, dtype=None) -> torch.Tensor:
        """Critic-target rates eps_ij: adv_eps for every other agent, 0 on the diagonal."""
        eye = torch.eye(n, device=device, dtype=dtype)
        return self.cfg.adv_eps * (1.0 - eye)

    def actor_rate(self, n: int, device=None, dtype=None) -> torch.Tensor:
        """Actor rates eps_ij: same team adv_eps_s, other team adv_eps, self 0 (``cfg.teams``; None: one team)."""
        cfg = self.cfg
        teams = torch.as_tensor(list(cfg.teams) if cfg.teams is not None else [0] * n, device=device)
        if teams.numel() != n:
            raise ValueError(f"teams needs one entry per agent ({n}), got {teams.numel()}")
        same = (teams.view(n, 1) == teams.view(1, n)).to(dtype or torch.get_default_dtype())
        rate = cfg.adv_eps + (cfg.adv_eps_s - cfg.adv_eps) * same
        return rate * (1.0 - torch.eye(n, device=device, dtype=rate.dtype))

    def target_joint_action(self, nets: JointNets, p: PreparedBatch, joint: torch.Tensor) -> torch.Tensor:
        rate = self.critic_rate(nets.n, nets.device, nets.dtype)
        return adversarial_joint_action(nets.target_critics, nets, p.flat_next, joint, rate)

    def actor_value(self, nets: JointNets, p: PreparedBatch, a: torch.Tensor,
                    own: OwnActionCritic | None = None) -> torch.Tensor:
        rate = self.actor_rate(nets.n, nets.device, nets.dtype)
        joint = adversarial_joint_action(nets.critics, nets, p.flat_obs, replace_own_action(p.actions, a), rate)
        return nets.critics(nets.critic_input(p.flat_obs, joint), frozen=True)


def adversarial_joint_action(critics: StackedMLP, nets: JointNets, flat_obs: torch.Tensor, joint: torch.Tensor,
                             rate: torch.Tensor) -> torch.Tensor:
    """M3DDPG (Li et al. 2019): the other agents' actions moved one normalised step along d(-Q_i)/d a_j of
    ``critics`` (frozen); the shift is a constant (no gradient through its direction). joint (n, B, n, A)."""
    probe = joint.detach().requires_grad_(True)
    with torch.enable_grad():
        q = critics(nets.critic_input(flat_obs, probe), frozen=True)
        (g,) = torch.autograd.grad(-q.sum(), probe)
    return m3ddpg_shift(joint, g, rate)

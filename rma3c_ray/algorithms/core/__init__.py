"""Pure-PyTorch learner core of MADDPG / M3DDPG / RMA3C, batched over agents (no Ray/RLlib imports).

nets:    StackedMLP, JointNets            (per-agent networks stacked along a leading agent dim)
losses:  pure tensor functions            (each names the paper equation it implements)
update:  UpdateConfig and the steps of one learner round (critic, actor, adversary, simultaneous GDA, polyak);
         the update rules that compose them are classes in the algorithms' folders (maddpg/update_rule.py, ...)
runtime: tune_malloc                      (opt-in process setting: keep freed CPU memory for reuse),
         bf16_unsupported                 (can this device run the learner's bf16 precision fast?)
"""

from .losses import (actor_loss, adversary_loss, clip_grad_norm_per_agent_, clip_grad_norm_per_tensor_,
                     critic_loss, gumbel_softmax, m3ddpg_shift, polyak_, replace_own_action, sample_gumbel_softmax,
                     sample_uniform, td_target)
from .nets import PRECISIONS, JointNets, StackedMLP, make_sequential
from .runtime import bf16_unsupported, tune_malloc
from .update import (CLIPPERS, OwnActionCritic, Perturber, PreparedBatch, UpdateConfig, actor_step,
                     adversary_diagnostics, adversary_step, critic_step, grad_reverse,
                     make_optimizers, mean_metrics, next_joint_action, polyak_pairs, prepare_batch,
                     simultaneous_gda_step)

__all__ = [
    "StackedMLP", "JointNets", "make_sequential",
    "gumbel_softmax", "sample_gumbel_softmax", "sample_uniform", "td_target", "critic_loss", "actor_loss",
    "adversary_loss", "replace_own_action", "m3ddpg_shift", "polyak_", "clip_grad_norm_per_agent_",
    "clip_grad_norm_per_tensor_", "UpdateConfig", "Perturber", "PreparedBatch", "prepare_batch", "OwnActionCritic",
    "next_joint_action", "critic_step", "actor_step", "adversary_step", "simultaneous_gda_step",
    "polyak_pairs", "mean_metrics", "adversary_diagnostics", "make_optimizers",
    "grad_reverse", "CLIPPERS", "tune_malloc", "bf16_unsupported", "PRECISIONS",
]

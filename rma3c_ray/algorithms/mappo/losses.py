"""MAPPO's losses and GAE as pure functions of arrays / tensors (unit-tested against hand-computed values).

Yu et al. 2022 ("The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games"), eqs. for the actor
and critic objectives, as implemented in marlbenchmark/on-policy ``r_mappo.py``:
  actor:  L_pi = -mean( min(r A, clip(r, 1-eps, 1+eps) A) ) - c_ent * mean(H(pi)),  r = pi(a|o) / pi_old(a|o)
  critic: L_V  = mean( max( huber(R_hat - V), huber(R_hat - V_clip) ) ),
          V_clip = V_old + clip(V - V_old, -eps_v, eps_v), R_hat = ValueNorm.normalize(return)
GAE (Schulman et al. 2016): delta_t = r_t + gamma (1 - term_t) V_{t+1} - V_t, A_t = delta_t + gamma lambda A_{t+1}
within an episode chunk; computed by RLlib's own ``compute_value_targets``.
"""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.utils.postprocessing.value_predictions import compute_value_targets


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return x.mean()
    return x[mask].sum() / mask.sum().clamp(min=1)


def ppo_clip_loss(ratio: torch.Tensor, adv: torch.Tensor, clip: float, mask=None) -> torch.Tensor:
    """-mean(min(r A, clip(r) A)): PPO's clipped surrogate, to minimise."""
    surr = torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
    return -masked_mean(surr, mask)


def huber(err: torch.Tensor, delta: float) -> torch.Tensor:
    """Elementwise Huber: e^2/2 for |e| <= delta, delta (|e| - delta/2) beyond. (marlbenchmark's own
    ``huber_loss`` tests ``e > delta`` instead of ``|e| > delta``, so it is 0 for e < -delta; this is the
    textbook function, as ``torch.nn.functional.huber_loss``.)"""
    a = err.abs()
    return torch.where(a <= delta, 0.5 * err ** 2, delta * (a - 0.5 * delta))


def clipped_value_loss(values: torch.Tensor, old_values: torch.Tensor, targets: torch.Tensor, *, clip: float,
                       delta: float, mask=None) -> torch.Tensor:
    """marlbenchmark's ``cal_value_loss`` (use_clipped_value_loss, use_huber_loss): all in normalised units."""
    clipped = old_values + (values - old_values).clamp(-clip, clip)
    loss = torch.max(huber(targets - values, delta), huber(targets - clipped, delta))
    return masked_mean(loss, mask)


def gae(rewards, values, terminateds, truncateds, gamma: float, lambda_: float) -> tuple[np.ndarray, np.ndarray]:
    """(advantages, value targets) over concatenated episode chunks, each extended by one bootstrap row whose
    value is V(s_T) and whose reward is 0 (RLlib's ``AddOneTsToEpisodesAndTruncate`` layout: the last real row
    of a chunk carries ``terminated`` or ``truncated``; the bootstrap row carries neither). A terminated chunk
    does not bootstrap; a truncated one (cut mid-episode) bootstraps from V(s_T). (A finished MPE episode arrives
    terminated: see config.py, "Episode ends".)"""
    values = np.asarray(values, np.float32)
    targets = compute_value_targets(values=values, rewards=np.asarray(rewards, np.float32),
                                    terminateds=np.asarray(terminateds, np.float32),
                                    truncateds=np.asarray(truncateds, np.float32), gamma=gamma, lambda_=lambda_)
    return targets - values, targets

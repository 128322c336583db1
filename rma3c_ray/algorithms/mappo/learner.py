"""MAPPO's TorchLearner: RLlib's PPOTorchLearner (its connector pipeline with the bootstrap timestep, entropy
scheduler, optimizer/grad-clip/update loop) with three MAPPO changes:

1. the learner connector gets ``AddCentralObs`` (true joint observation per row) and ``CentralizedGAE`` in place
   of RLlib's per-module ``GeneralAdvantageEstimation``;
2. two optimizers, one per module, as marlbenchmark's separate actor / critic Adam (lr ``actor_lr`` /
   ``critic_lr``, eps ``opti_eps``); RLlib clips each module's gradients separately by global norm
   (``grad_clip``), as marlbenchmark clips actor and critic separately (max_grad_norm);
3. the losses (``losses.py``): the actor's clipped surrogate + entropy bonus, and the critic's clipped Huber loss
   on value-normalised targets. The value normaliser is updated with each minibatch's returns right before
   they are normalised, as marlbenchmark's ``cal_value_loss`` does. A non-finite loss stops training with
   ``NumericalFault`` (the CLI marks the run FAILED and keeps the last good checkpoint), before any step.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import AddOneTsToEpisodesAndTruncate, GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import ENTROPY_KEY, POLICY_LOSS_KEY, VF_LOSS_KEY
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.torch_utils import explained_variance

from rma3c_ray.algorithms.mappo.connectors import AddCentralObs, CentralizedGAE
from rma3c_ray.algorithms.mappo.losses import clipped_value_loss, masked_mean, ppo_clip_loss
from rma3c_ray.algorithms.mappo.module import CRITIC_ID, POLICY_ID
from rma3c_ray.errors import NumericalFault


class MAPPOTorchLearner(PPOTorchLearner):
    def build(self) -> None:
        super().build()
        self._num_minibatch_updates = 0
        pipe = self._learner_connector
        if pipe is not None and self.config.add_default_connectors_to_learner_pipeline:
            pipe.insert_after(AddOneTsToEpisodesAndTruncate, AddCentralObs(agents=self.config.task_info()["agents"]))
            pipe.remove(GeneralAdvantageEstimation)
            pipe.append(CentralizedGAE(gamma=self.config.gamma, lambda_=self.config.lambda_,
                                       use_valuenorm=self.config.use_valuenorm))

    @classmethod
    def rl_module_required_apis(cls) -> list[type]:
        return []  # the actor has no value function; the critic is its own module

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        module = self._module[module_id]
        params = self.get_parameters(module)
        lr = config.critic_lr if module_id == CRITIC_ID else config.actor_lr
        self.register_optimizer(module_id=module_id, optimizer=torch.optim.Adam(params, lr=lr, eps=config.opti_eps),
                                params=params, lr_or_lr_schedule=lr)

    def compute_losses(self, *, fwd_out: dict[str, Any], batch: dict[str, Any]) -> dict[str, Any]:
        if POLICY_ID not in fwd_out:
            return {}
        cfg = self.config.get_config_for_module(POLICY_ID)
        b, out = batch[POLICY_ID], fwd_out[POLICY_ID]
        mask = b.get(Columns.LOSS_MASK)
        actor = self.module[POLICY_ID].unwrapped()
        dist = actor.get_train_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
        logp = dist.logp(b[Columns.ACTIONS])
        ratio = torch.exp(logp - b[Columns.ACTION_LOGP])
        policy_loss = ppo_clip_loss(ratio, b[Postprocessing.ADVANTAGES], cfg.clip_param, mask)
        entropy = masked_mean(dist.entropy(), mask)
        ent_coeff = self.entropy_coeff_schedulers_per_module[POLICY_ID].get_current_value()
        actor_loss = policy_loss - ent_coeff * entropy

        critic = self.module[CRITIC_ID].unwrapped()
        values = critic.compute_values(b)
        returns = b[Postprocessing.VALUE_TARGETS]
        if cfg.use_valuenorm:
            critic.value_norm.update(returns[mask] if mask is not None else returns)
            targets = critic.value_norm.normalize(returns)
        else:
            targets = returns
        value_loss = clipped_value_loss(values, b[Columns.VF_PREDS], targets, clip=cfg.vf_clip_param,
                                        delta=cfg.huber_delta, mask=mask)
        if not (torch.isfinite(actor_loss) and torch.isfinite(value_loss)):
            bad = [n for n, v in (("actor_loss", actor_loss), ("value_loss", value_loss)) if not torch.isfinite(v)]
            raise NumericalFault(f"non-finite {', '.join(bad)} in mappo update {self._num_minibatch_updates + 1}")
        self._num_minibatch_updates += 1
        with torch.no_grad():
            m = mask if mask is not None else torch.ones_like(logp, dtype=torch.bool)
            approx_kl = masked_mean(b[Columns.ACTION_LOGP] - logp, m)
            clip_frac = masked_mean(((ratio - 1.0).abs() > cfg.clip_param).float(), m)
            v_ret = critic.value_norm.denormalize(values) if cfg.use_valuenorm else values
            mean, var = critic.value_norm.mean_var()
        self.metrics.log_dict({POLICY_LOSS_KEY: policy_loss, ENTROPY_KEY: entropy, "actor_loss": actor_loss,
                               "approx_kl": approx_kl, "clip_fraction": clip_frac}, key=POLICY_ID, window=1)
        self.metrics.log_dict({VF_LOSS_KEY: value_loss, "vf_explained_var": explained_variance(returns[m], v_ret[m]),
                               "value_norm_mean": mean, "value_norm_std": var.sqrt(),
                               "value_mean": masked_mean(v_ret, m)}, key=CRITIC_ID, window=1)
        return {POLICY_ID: actor_loss, CRITIC_ID: cfg.vf_loss_coeff * value_loss}

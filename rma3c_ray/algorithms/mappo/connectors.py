"""MAPPO's two learner-connector pieces (they run on the learner only; env runners never see them).

``AddCentralObs``   runs right after RLlib's ``AddOneTsToEpisodesAndTruncate``: for every agent's row at
                    timestep t it adds column ``CENTRAL_OBS`` = concat_j info_j[t]["true_obs"] over all agents j
                    in the task's fixed agent order, i.e. the TRUE joint observation at that timestep, read from
                    the episodes' infos (``PerturbedEnv`` stores every agent's true observation there). It uses
                    RLlib's own row layout (``add_n_batch_items`` per single-agent episode), so the column lines up
                    with the ``obs`` column row by row.
``CentralizedGAE``  replaces RLlib's ``GeneralAdvantageEstimation`` (which asks each module for its own value):
                    V = ValueNorm.denormalize(central_vf(CENTRAL_OBS)), then GAE with RLlib's
                    ``compute_value_targets``; advantages are standardised over the real (loss-mask) rows
                    (marlbenchmark: (A - mean) / (std + 1e-5)); writes ``advantages``, ``value_targets`` (returns, in
                    return units) and ``vf_preds`` (the old critic output, normalised units, for value clipping).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.numpy import convert_to_numpy

from rma3c_ray.algorithms.mappo.losses import gae
from rma3c_ray.algorithms.mappo.module import CENTRAL_OBS, CRITIC_ID, POLICY_ID


class AddCentralObs(ConnectorV2):
    def __init__(self, input_observation_space=None, input_action_space=None, *, agents: Sequence[str] = ()):
        super().__init__(input_observation_space, input_action_space)
        self.agents = list(agents)

    def _joint_true_obs(self, ma_episode) -> np.ndarray:
        """(len + 1, sum obs dims): the true joint observation at every timestep of this (extended) chunk."""
        lens = {len(ma_episode.agent_episodes[a]) for a in self.agents}
        if len(lens) != 1:
            raise ValueError(f"mappo needs every agent to act at every step; episode chunk lengths differ: {lens}")
        n = lens.pop()
        parts = []
        for a in self.agents:
            infos = ma_episode.agent_episodes[a].get_infos(slice(0, n))
            parts.append(np.stack([np.asarray(i["true_obs"], np.float32) for i in infos]))
        return np.concatenate(parts, axis=1)

    def __call__(self, *, rl_module, batch: dict[str, Any], episodes, explore=None, shared_data=None, **kwargs):
        if CENTRAL_OBS in batch:
            return batch
        by_id = {}
        for ep in episodes:
            by_id[ep.id_] = self._joint_true_obs(ep)
        for sa in self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False):
            joint = by_id[sa.multi_agent_episode_id]
            n = len(sa)
            self.add_n_batch_items(batch, CENTRAL_OBS, items_to_add=joint[:n], num_items=n, single_agent_episode=sa)
        return batch


class CentralizedGAE(ConnectorV2):
    def __init__(self, input_observation_space=None, input_action_space=None, *, gamma: float, lambda_: float,
                 use_valuenorm: bool = True):
        super().__init__(input_observation_space, input_action_space)
        self.gamma, self.lambda_, self.use_valuenorm = float(gamma), float(lambda_), bool(use_valuenorm)

    def __call__(self, *, rl_module, batch: dict[str, Any], episodes, explore=None, shared_data=None, **kwargs):
        if POLICY_ID not in batch:
            return batch
        b = batch[POLICY_ID]
        critic = rl_module[CRITIC_ID].unwrapped()
        with torch.no_grad():
            v_norm = critic.compute_values(b)
            v = critic.value_norm.denormalize(v_norm) if self.use_valuenorm else v_norm
        device = v_norm.device
        values = convert_to_numpy(v).astype(np.float32)
        mask = convert_to_numpy(b[Columns.LOSS_MASK]).astype(bool)
        adv, targets = gae(convert_to_numpy(b[Columns.REWARDS]), values, convert_to_numpy(b[Columns.TERMINATEDS]),
                           convert_to_numpy(b[Columns.TRUNCATEDS]), self.gamma, self.lambda_)
        real = adv[mask]
        adv = ((adv - real.mean()) / (real.std() + 1e-5)).astype(np.float32)
        b[Postprocessing.ADVANTAGES] = torch.as_tensor(adv, device=device)
        b[Postprocessing.VALUE_TARGETS] = torch.as_tensor(targets, device=device)
        b[Columns.VF_PREDS] = v_norm.detach()
        return batch

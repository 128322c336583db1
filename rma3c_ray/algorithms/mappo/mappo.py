"""MAPPO (Yu et al. 2022) on RLlib's new API stack, built on RLlib's PPO.

From PPO it keeps the config, the env runners (RLlib's MultiAgentEnvRunner, shared actor), the learner
(PPOTorchLearner: bootstrap timestep, entropy schedule, update loop) and checkpointing. MAPPO adds a learner-only
centralized value module on the agents' TRUE joint observation, GAE from it, value normalisation and a clipped
Huber value loss (see ``learner.py``, ``connectors.py``).

training_step, in named phases:
  1. sample  - env runners step ``num_envs_per_env_runner`` env copies for ``steps_per_iteration`` env steps with
               the shared actor (acting on perturbed observations under w/ N or w/ chi*);
  2. stats   - episode returns (sum over agents and steps, paper units), stitched across iteration boundaries;
  3. learn   - ``num_epochs`` passes of ``num_mini_batch`` minibatches over the whole on-policy batch;
  4. sync    - the actor's weights (only: the critic is learner-only) go back to the env runners.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from ray.rllib.algorithms.ppo import PPO
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.utils.metrics import (
    ALL_MODULES,
    ENV_RUNNER_RESULTS,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_MODULE_STEPS_TRAINED_LIFETIME,
)

from rma3c_ray.algorithms.common.family import THREAT_SETTINGS, FamilyAlgorithm
from rma3c_ray.algorithms.common.perturbers import padded_budget
from rma3c_ray.algorithms.mappo.config import MAPPOConfig
from rma3c_ray.algorithms.mappo.env_runner import MAPPOEnvRunner
from rma3c_ray.algorithms.mappo.inference import SharedPolicy
from rma3c_ray.algorithms.mappo.module import CRITIC_ID, POLICY_ID
from rma3c_ray.perturbation.attacks import ATTACKS, EnvSideAttack, make_attack

# learner metric (module, RLlib key) -> family metric
LOSS_METRICS = [(POLICY_ID, "policy_loss", "loss/policy_loss"), (POLICY_ID, "actor_loss", "loss/actor_loss"),
                (CRITIC_ID, "vf_loss", "loss/value_loss"), (CRITIC_ID, "vf_loss", "loss/critic_loss"),
                (POLICY_ID, "entropy", "entropy"), (POLICY_ID, "approx_kl", "approx_kl"),
                (POLICY_ID, "clip_fraction", "clip_fraction"), (CRITIC_ID, "vf_explained_var", "vf_explained_var"),
                (CRITIC_ID, "value_norm_mean", "value_norm_mean"), (CRITIC_ID, "value_norm_std", "value_norm_std"),
                (CRITIC_ID, "value_mean", "value_mean")]


class MAPPO(FamilyAlgorithm, PPO):
    config_class = MAPPOConfig
    POLICY_MODULE_ID = POLICY_ID  # the exported policy: the shared actor (the critic is learner-only)

    def setup(self, config):
        super().setup(config)
        self.setup_family()
        self._partial: dict[str, np.ndarray] = {}  # episode id -> per-agent return so far (episode not done yet)

    # ----------------------------------------------------------------------------------- phases
    def _sample(self):
        return synchronous_parallel_sample(worker_set=self.env_runner_group,
                                           max_env_steps=self.config.steps_per_iteration,
                                           sample_timeout_s=self.config.sample_timeout_s,
                                           _uses_new_env_runners=True, _return_metrics=True)

    def _episode_stats(self, episodes) -> tuple[int, list[np.ndarray]]:
        """Env steps of the chunks, and per-agent returns of the episodes that finished in them. A chunk that
        continues an episode of an earlier iteration adds to that episode's running sums; an episode whose start
        this run did not see (restored mid-episode) is not reported."""
        agents = self.task_info["agents"]
        steps, done = 0, []
        for ep in episodes:
            steps += ep.env_steps()
            per_agent = np.array([float(np.sum(ep.agent_episodes[a].get_rewards())) if a in ep.agent_episodes else 0.0
                                  for a in agents])
            if ep.env_t_started == 0:
                total = per_agent
            elif ep.id_ in self._partial:
                total = self._partial.pop(ep.id_) + per_agent
            else:
                total = None
            if ep.is_done:
                self._partial.pop(ep.id_, None)
                if total is not None:
                    done.append(total)
            elif total is not None:
                self._partial[ep.id_] = total
        return steps, done

    def _learn(self, episodes) -> list:
        cfg = self.config
        rows = sum(len(sa) + 1 for ep in episodes for sa in ep.agent_episodes.values())  # +1: bootstrap row
        minibatch = -(-rows // cfg.num_mini_batch)
        return self.learner_group.update(
            episodes=episodes,
            timesteps={
                NUM_ENV_STEPS_SAMPLED_LIFETIME: self.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME)),
                NUM_MODULE_STEPS_TRAINED_LIFETIME: self.metrics.peek(
                    (LEARNER_RESULTS, ALL_MODULES, NUM_MODULE_STEPS_TRAINED_LIFETIME), default=0),
            },
            num_epochs=cfg.num_epochs, minibatch_size=minibatch,
            shuffle_batch_per_epoch=cfg.num_mini_batch > 1)

    def _sync_policy(self, env_runner_group=None, remote_worker_ids=None) -> None:
        """The actor's weights to the env runners: RLlib's own weight sync (PPO's), restricted to the shared actor's
        inference-only state; the learner-only critic is never sent."""
        (env_runner_group or self.env_runner_group).sync_weights(
            policies=[POLICY_ID], from_worker_or_learner_group=self.learner_group,
            to_worker_indices=remote_worker_ids, inference_only=True)

    def training_step(self) -> None:
        t0 = time.perf_counter()
        episodes, runner_metrics = self._sample()
        c = self.counters
        if not episodes:  # every env runner failed this round (RLlib restarts them): nothing to learn from
            self._family_metrics = self._iteration_metrics(0, 0, 0.0, 0.0)
            return
        self.metrics.aggregate(runner_metrics, key=ENV_RUNNER_RESULTS)
        steps, finished = self._episode_stats(episodes)
        t_sample = time.perf_counter() - t0
        learner_results = self._learn(episodes)
        self.metrics.aggregate(learner_results, key=LEARNER_RESULTS)
        self._sync_policy()
        dt = time.perf_counter() - t0

        n_updates = self.config.num_epochs * self.config.num_mini_batch
        c["env_steps"] += steps
        c["episodes"] += len(finished)
        c["updates"] += n_updates
        m = self._iteration_metrics(steps, n_updates, dt, t_sample)
        m["learn_s"] = dt - t_sample
        if finished:
            arr = np.array(finished)
            m.update(self._episode_metrics(arr.sum(axis=1), arr))
        m.update(self._loss_metrics(learner_results[0] if learner_results else {}))
        self._family_metrics = m

    @staticmethod
    def _loss_metrics(res: dict) -> dict:
        out = {}
        for mid, key, name in LOSS_METRICS:
            s = res.get(mid, {}).get(key)
            if s is not None:
                out[name] = float(np.asarray(s.peek() if hasattr(s, "peek") else s))
        return out

    # ------------------------------------------------------------------------------ checkpoints
    def export_settings(self) -> dict:
        c = self.config
        return {"hidden": list(c.hidden), "layer_norm": c.layer_norm, "d": c.d, "reward_mode": c.reward_mode,
                "episode_len": c.episode_len, "action_mode": "discrete", **self.threat_settings()}

    def policy_meta(self) -> dict:
        return {**super().policy_meta(), "act_dim": self.task_info["act_dim"]}

    def _restore_extra(self, path, state: dict) -> None:
        # the env runners' ongoing episodes are not in the checkpoint: only episodes started from here on count
        self._partial = {}

    @classmethod
    def policy_runner(cls, policy: dict, perturb: str = "none", *, seed: int = 0, d: float | None = None,
                      num_envs: int = 8, threat: dict | None = None, attack: dict | None = None) -> MAPPOEnvRunner:
        """A local MAPPOEnvRunner (RLlib's MultiAgentEnvRunner) acting with the policy's shared actor under
        ``perturb``: same envs and perturbation modes as training, actions sampled as in training; a per-state
        attack (``random-vertex``, ``mad``) runs inside the env (``attacks.EnvSideAttack``). ``threat``: the
        threat model's settings over the policy's own."""
        meta = policy["meta"]
        s = meta["settings"]
        episode_len = int(s["episode_len"])
        settings = {"hidden": s["hidden"], "layer_norm": bool(s["layer_norm"]), "reward_mode": s["reward_mode"],
                    "episode_len": episode_len, "d": float(s["d"] if d is None else d), "num_env_runners": 0,
                    "num_envs_per_env_runner": int(num_envs), "steps_per_iteration": episode_len * int(num_envs),
                    **{k: s[k] for k in THREAT_SETTINGS if k in s}, **(threat or {})}
        is_attack = perturb in ATTACKS
        cfg = MAPPOConfig.for_task(meta["task"], seed, "none" if is_attack else perturb, settings)
        if is_attack:
            info = cfg.task_info()
            pol = SharedPolicy(policy)
            g = torch.Generator().manual_seed(int(seed) * 1000 + 17)
            atk = make_attack(perturb, float(cfg.d), padded_budget(info["obs_dims"], cfg.budget_scale()),
                              actor_logits=pol.logits, generator=g, **(attack or {}))
            cfg.env_config = {**cfg.env_config, "perturb": "adversary",
                              "adversary": EnvSideAttack(atk, info["agents"], info["obs_dims"])}
        runner = MAPPOEnvRunner(config=cfg, worker_index=0)
        runner.module.set_state({POLICY_ID: {k: v.numpy() for k, v in policy["state_dict"].items()}})
        return runner

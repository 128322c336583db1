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

import json
import os
import time
from pathlib import Path

import numpy as np
from ray.rllib.algorithms.ppo import PPO
from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.utils.metrics import (
    ALL_MODULES,
    ENV_RUNNER_RESULTS,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_MODULE_STEPS_TRAINED_LIFETIME,
)

from rma3c_ray.perturbation.chi_star import POLICY_FILE, save_policy
from rma3c_ray.algorithms.mappo.config import MAPPOConfig
from rma3c_ray.algorithms.mappo.module import CRITIC_ID, POLICY_ID
from rma3c_ray.checkpoints import verify, write_manifest

STATE_FILE = "family_state.json"


class MAPPO(PPO):
    @classmethod
    def get_default_config(cls) -> MAPPOConfig:
        return MAPPOConfig(cls)

    def setup(self, config):
        super().setup(config)
        self.task_info = self.config.task_info()
        self.counters = {"env_steps": 0, "episodes": 0, "updates": 0, "env_runner_restarts": 0}
        self._partial: dict[str, np.ndarray] = {}  # episode id -> per-agent return so far (episode not done yet)
        self._family_metrics: dict = {}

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
            self._family_metrics = {"env_steps": 0, "env_steps_lifetime": c["env_steps"], "updates": 0,
                                    "episodes_lifetime": c["episodes"], "updates_lifetime": c["updates"],
                                    "env_steps_per_s": 0.0, "env_runner_restarts": c["env_runner_restarts"]}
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
        m = {"env_steps": steps, "env_steps_lifetime": c["env_steps"], "episodes_lifetime": c["episodes"],
             "updates": n_updates, "updates_lifetime": c["updates"],
             "env_steps_per_s": steps / dt if dt > 0 else 0.0,
             "sample_steps_per_s": steps / t_sample if t_sample > 0 else 0.0,
             "learn_s": dt - t_sample, "env_runner_restarts": c["env_runner_restarts"]}
        if finished:
            arr = np.array(finished)
            rets = arr.sum(axis=1)
            m["episodes"] = len(finished)
            m["episode_return_mean"] = float(rets.mean())
            m["episode_return_std"] = float(rets.std())
            m["episode_returns"] = rets.tolist()  # per episode, for exact windows (not an MLflow metric)
            for a, v in zip(self.task_info["agents"], arr.mean(axis=0)):
                m[f"agent_return/{a}"] = float(v)
        res = learner_results[0] if learner_results else {}

        def val(mid, key):
            s = res.get(mid, {}).get(key)
            if s is None:
                return None
            v = s.peek() if hasattr(s, "peek") else s
            return float(np.asarray(v))

        for mid, key, name in [(POLICY_ID, "policy_loss", "loss/policy_loss"), (POLICY_ID, "actor_loss", "loss/actor_loss"),
                               (CRITIC_ID, "vf_loss", "loss/value_loss"), (CRITIC_ID, "vf_loss", "loss/critic_loss"),
                               (POLICY_ID, "entropy", "entropy"), (POLICY_ID, "approx_kl", "approx_kl"),
                               (POLICY_ID, "clip_fraction", "clip_fraction"),
                               (CRITIC_ID, "vf_explained_var", "vf_explained_var"),
                               (CRITIC_ID, "value_norm_mean", "value_norm_mean"),
                               (CRITIC_ID, "value_norm_std", "value_norm_std"), (CRITIC_ID, "value_mean", "value_mean")]:
            v = val(mid, key)
            if v is not None:
                m[name] = v
        self._family_metrics = m

    def step(self):
        result = super().step()
        result["family"] = dict(self._family_metrics)
        return result

    # ---------------------------------------------------------------------------- fault tolerance
    def restore_env_runners(self, env_runner_group):
        """Restarted env runners get the current actor (RLlib's default restore also sends connector states)."""
        if env_runner_group is None:
            return []
        restored = env_runner_group.probe_unhealthy_env_runners()
        if restored:
            self.counters["env_runner_restarts"] += len(restored)
            self._sync_policy(env_runner_group, remote_worker_ids=restored)
        return restored

    # ------------------------------------------------------------------------------ checkpoints
    def export_settings(self) -> dict:
        """The settings that rebuild this run's actor and envs (evaluation)."""
        c = self.config
        return {"hidden": list(c.hidden), "layer_norm": c.layer_norm, "d": c.d, "reward_mode": c.reward_mode,
                "episode_len": c.episode_len, "action_mode": "discrete"}

    def save_to_path(self, path=None, *args, **kwargs):
        """RLlib's checkpoint (learner: both modules, value normaliser, optimizers) plus the family's counters, the
        exported actor (``policy.pt``) and the integrity manifest (``rma3c_ray.checkpoints``)."""
        path = super().save_to_path(path, *args, **kwargs)
        p = Path(path)
        state = {"counters": self.counters, "iteration": self.iteration, "task": self.config.task, "algo": self.config.algo_name,
                 "obs_dims": self.task_info["obs_dims"], "act_dim": self.task_info["act_dim"]}
        tmp = p / (STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, p / STATE_FILE)
        actor = self.learner_group.get_state(components=f"{COMPONENT_LEARNER}/{COMPONENT_RL_MODULE}/{POLICY_ID}",
                                             inference_only=True)[COMPONENT_LEARNER][COMPONENT_RL_MODULE][POLICY_ID]
        save_policy(p / POLICY_FILE, actor,
                    {"algo": self.config.algo_name, "task": self.config.task, "obs_dims": self.task_info["obs_dims"],
                     "act_dim": self.task_info["act_dim"], "seed": self.config.seed, "iteration": self.iteration,
                     "settings": self.export_settings()})
        write_manifest(p)  # last: a checkpoint without a valid manifest is never loaded
        return path

    def restore_from_path(self, path, *args, **kwargs):
        p = Path(path)
        verify(p)  # before anything is unpickled
        f = p / STATE_FILE
        if not f.is_file():
            from rma3c_ray.errors import UserError

            raise UserError(f"{path} is not a mappo checkpoint (no {STATE_FILE})")
        state = json.loads(f.read_text())
        if state["obs_dims"] != self.task_info["obs_dims"] or state["act_dim"] != self.task_info["act_dim"]:
            from rma3c_ray.errors import UserError

            raise UserError(f"checkpoint {path} is from task {state['task']!r} (observation sizes "
                            f"{state['obs_dims']}), this run is on {self.config.task!r} ({self.task_info['obs_dims']})")
        super().restore_from_path(path, *args, **kwargs)
        self.counters.update(state["counters"])
        # the env runners' ongoing episodes are not in the checkpoint: only episodes started from here on count
        self._partial = {}
        self._sync_policy()

"""MADDPG (Lowe et al. 2017) on RLlib's new API stack; M3DDPG and RMA3C subclass it.

training_step, in named phases:
  1. sample  - env runners step their env copies with the current actors (and adversaries); true
               observations come back as aligned joint transitions;
  2. store   - transitions go into the joint replay buffer;
  3. learn   - once ``warmup_steps`` transitions are stored, one update round per ``train_every`` env steps,
               each on a fresh uniform minibatch, run by the LearnerGroup's TorchLearner;
  4. sync    - actors (+ adversaries) go back to the env runners.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

from rma3c_ray.algorithms.common.buffer import JointReplayBuffer
from rma3c_ray.perturbation.chi_star import POLICY_FILE, save_policy
from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.maddpg.module import MODULE_ID
from rma3c_ray.checkpoints import verify, write_manifest

BUFFER_FILE = "replay_buffer.npz"
STATE_FILE = "family_state.json"


class MADDPG(Algorithm):
    @classmethod
    def get_default_config(cls) -> MADDPGConfig:
        return MADDPGConfig(cls)

    def setup(self, config):
        super().setup(config)
        info = self.config.task_info()
        self.task_info = info
        self.buffer = JointReplayBuffer(self.config.buffer_size, len(info["agents"]), max(info["obs_dims"]),
                                        info["act_dim"])
        self.np_rng = np.random.default_rng(int(self.config.seed or 0) + 1)
        self.counters = {"env_steps": 0, "episodes": 0, "updates": 0, "steps_since_update": 0,
                         "env_runner_restarts": 0}
        self._sync_policy()

    # ----------------------------------------------------------------------------------- phases
    def _sample(self) -> list[dict]:
        cfg = self.config
        n_remote = self.env_runner_group.num_healthy_remote_workers()
        per_runner = -(-cfg.steps_per_iteration // max(1, n_remote))
        return self.env_runner_group.foreach_env_runner(
            lambda r: r.sample(num_env_steps=per_runner), local_env_runner=n_remote == 0)

    def _learn(self, new_steps: int) -> int:
        cfg = self.config
        c = self.counters
        if len(self.buffer) < cfg.warmup_steps:
            return 0  # as openai/maddpg: no update, and no backlog, before the warm-up is full
        c["steps_since_update"] += new_steps
        n_updates = c["steps_since_update"] // cfg.train_every
        c["steps_since_update"] -= n_updates * cfg.train_every
        B = cfg.train_batch_size_per_learner
        for _ in range(n_updates):
            batch = self.buffer.sample(B, self.np_rng)
            self.learner_group.update(batch=MultiAgentBatch({MODULE_ID: SampleBatch(batch)}, env_steps=B))
        c["updates"] += n_updates
        return n_updates

    def _sync_policy(self) -> None:
        state = self.learner_group.get_state(components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE,
                                             inference_only=True)[COMPONENT_LEARNER][COMPONENT_RL_MODULE]
        weights = state[MODULE_ID]
        self.env_runner_group.foreach_env_runner(lambda r: r.set_policy_state(weights), local_env_runner=True)

    def load_actors(self, state: dict) -> None:
        """Put a trained policy's actors (a ``policy.pt`` state dict) into the learner, targets included, and
        onto the env runners; used to train a best-response adversary against a frozen policy."""
        import torch

        prefix = "nets.actors."
        actors = {k[len(prefix):]: torch.as_tensor(v) for k, v in state.items() if k.startswith(prefix)}

        def _load(learner):
            nets = learner.module[MODULE_ID].nets
            nets.actors.load_state_dict(actors)
            nets.target_actors.load_state_dict(actors)
            return True

        self.learner_group.foreach_learner(_load)
        self._sync_policy()

    def _learner_metrics(self) -> dict:
        out = self.learner_group.foreach_learner(lambda learner: learner.pop_metrics())
        results = [r.get() if hasattr(r, "get") else r for r in out] if not isinstance(out, dict) else [out]
        return results[0] if results else {}

    def training_step(self) -> None:
        t0 = time.perf_counter()
        samples = self._sample()
        eps = []
        steps = 0
        for s in samples:
            self.buffer.add(s["transitions"])
            eps += s["episodes"]
            steps += s["env_steps"]
        self.counters["env_steps"] += steps
        self.counters["episodes"] += len(eps)
        t_sample = time.perf_counter() - t0
        n_updates = self._learn(steps)
        if n_updates:
            self._sync_policy()
        dt = time.perf_counter() - t0
        m = {"env_steps": steps, "env_steps_lifetime": self.counters["env_steps"],
             "episodes_lifetime": self.counters["episodes"], "updates": n_updates,
             "updates_lifetime": self.counters["updates"], "buffer_size": len(self.buffer),
             "env_steps_per_s": steps / dt if dt > 0 else 0.0,
             "sample_steps_per_s": steps / t_sample if t_sample > 0 else 0.0,
             "env_runner_restarts": self.counters["env_runner_restarts"]}
        if eps:
            rets = np.array([e["return"] for e in eps])
            m["episode_return_mean"] = float(rets.mean())
            m["episode_return_std"] = float(rets.std())
            m["episode_returns"] = rets.tolist()  # per episode, for exact windows (not an MLflow metric)
            m["episodes"] = len(eps)
            per_agent = np.array([e["agent_returns"] for e in eps]).mean(axis=0)
            for a, v in zip(self.task_info["agents"], per_agent):
                m[f"agent_return/{a}"] = float(v)
        if n_updates:
            m.update({f"loss/{k}" if "loss" in k else k: v for k, v in self._learner_metrics().items()})
        self._family_metrics = m

    def step(self):
        result = super().step()
        result["family"] = dict(getattr(self, "_family_metrics", {}))
        return result

    # ---------------------------------------------------------------------------- fault tolerance
    def restore_env_runners(self, env_runner_group):
        """Restart crashed env runners (RLlib probes them) and give the restarted ones the current weights.
        The default restore syncs RLlib's own connector states, which this runner does not have."""
        if env_runner_group is None:
            return []
        restored = env_runner_group.probe_unhealthy_env_runners()
        if restored:
            self.counters["env_runner_restarts"] += len(restored)
            state = self.learner_group.get_state(components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE,
                                                 inference_only=True)[COMPONENT_LEARNER][COMPONENT_RL_MODULE]
            weights = state[MODULE_ID]
            env_runner_group.foreach_env_runner(lambda r: r.set_policy_state(weights),
                                                remote_worker_ids=restored, local_env_runner=False)
        return restored

    # ------------------------------------------------------------------------------ checkpoints
    def save_to_path(self, path=None, *args, **kwargs):
        """RLlib's checkpoint (learner, modules, optimizers) plus what new-stack checkpoints leave out:
        the replay buffer and the family's counters and sampling RNG."""
        path = super().save_to_path(path, *args, **kwargs)
        p = Path(path)
        self.buffer.save(p / BUFFER_FILE)
        state = {"counters": self.counters, "np_rng": self.np_rng.bit_generator.state,
                 "iteration": self.iteration, "task": self.config.task, "algo": self.config.algo_name,
                 "obs_dims": self.task_info["obs_dims"], "act_dim": self.task_info["act_dim"]}
        tmp = p / (STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, p / STATE_FILE)
        self._export_policy(p)
        write_manifest(p)  # last: a checkpoint without a valid manifest is never loaded
        return path

    def export_settings(self) -> dict:
        """The settings that rebuild this run's networks and envs (for evaluation and w/ chi*)."""
        c = self.config
        return {"hidden": list(c.hidden), "d": c.d, "reward_mode": c.reward_mode, "episode_len": c.episode_len}

    def _export_policy(self, path: Path) -> None:
        state = self.learner_group.get_state(components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE,
                                             inference_only=True)[COMPONENT_LEARNER][COMPONENT_RL_MODULE][MODULE_ID]
        save_policy(path / POLICY_FILE, state,
                    {"algo": self.config.algo_name, "task": self.config.task, "obs_dims": self.task_info["obs_dims"],
                     "seed": self.config.seed, "iteration": self.iteration, "settings": self.export_settings()})

    def restore_from_path(self, path, *args, **kwargs):
        p = Path(path)
        verify(p)  # before anything is unpickled
        state = json.loads((p / STATE_FILE).read_text())
        if state["obs_dims"] != self.task_info["obs_dims"] or state["act_dim"] != self.task_info["act_dim"]:
            from rma3c_ray.errors import UserError

            raise UserError(f"checkpoint {path} is from task {state['task']!r} (observation sizes "
                            f"{state['obs_dims']}), this run is on {self.config.task!r} ({self.task_info['obs_dims']})")
        super().restore_from_path(path, *args, **kwargs)
        self.buffer.load(p / BUFFER_FILE)
        self.counters.update(state["counters"])
        self.np_rng.bit_generator.state = state["np_rng"]
        self._sync_policy()

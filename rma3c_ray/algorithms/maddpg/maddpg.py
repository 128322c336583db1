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

import time
from pathlib import Path

import numpy as np
import torch
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

from rma3c_ray.algorithms.common.buffer import JointReplayBuffer
from rma3c_ray.algorithms.common.env_runner import JointEnvRunner
from rma3c_ray.algorithms.common.family import THREAT_SETTINGS, FamilyAlgorithm
from rma3c_ray.algorithms.maddpg.config import MADDPGConfig
from rma3c_ray.algorithms.maddpg.inference import CRITIC_PREFIX, JointPolicy
from rma3c_ray.algorithms.maddpg.module import MODULE_ID
from rma3c_ray.perturbation.attacks import ATTACKS, make_attack

BUFFER_FILE = "replay_buffer.npz"


class MADDPG(FamilyAlgorithm, Algorithm):
    config_class = MADDPGConfig
    POLICY_MODULE_ID = MODULE_ID

    def setup(self, config):
        super().setup(config)
        self.setup_family(steps_since_update=0)
        info = self.task_info
        self.buffer = JointReplayBuffer(self.config.buffer_size, len(info["agents"]), max(info["obs_dims"]),
                                        info["act_dim"])
        self.np_rng = np.random.default_rng(int(self.config.seed or 0) + 1)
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

    def _sync_policy(self, env_runner_group=None, remote_worker_ids=None) -> None:
        """Actors (+ adversaries) to the env runners: all of them, or the given (restarted) remote ones."""
        weights = self._module_state(MODULE_ID)
        (env_runner_group or self.env_runner_group).foreach_env_runner(
            lambda r: r.set_policy_state(weights), remote_worker_ids=remote_worker_ids,
            local_env_runner=remote_worker_ids is None)

    def load_actors(self, state: dict) -> None:
        """Put a trained policy's actors (a ``policy.pt`` state dict) into the learner, targets included, and
        onto the env runners; used to train a best-response adversary against a frozen policy."""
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
        m = self._iteration_metrics(steps, n_updates, time.perf_counter() - t0, t_sample)
        m["buffer_size"] = len(self.buffer)
        m.update(self._episode_metrics([e["return"] for e in eps], [e["agent_returns"] for e in eps]))
        if n_updates:
            m.update({f"loss/{k}" if "loss" in k else k: v for k, v in self._learner_metrics().items()})
        self._family_metrics = m

    # ------------------------------------------------------------------------------ checkpoints
    def export_settings(self) -> dict:
        c = self.config
        return {"hidden": list(c.hidden), "d": c.d, "reward_mode": c.reward_mode, "episode_len": c.episode_len,
                "noise_std": c.noise_std, "noise_low": c.noise_low, "noise_high": c.noise_high,
                **self.threat_settings()}

    def _policy_state(self) -> dict:
        """Actors (+ adversaries) and the centralized critics: the critic attack (``evaluate --perturb critic``)
        lowers the policy's own Q. The targets stay out."""
        full = self._module_state(self.POLICY_MODULE_ID, inference_only=False)
        state = self._module_state(self.POLICY_MODULE_ID)
        state.update({k: v for k, v in full.items() if k.startswith(CRITIC_PREFIX)})
        return state

    def _save_extra(self, path: Path) -> dict:
        """The replay buffer and the sampling RNG, which new-stack checkpoints leave out."""
        self.buffer.save(path / BUFFER_FILE)
        return {"np_rng": self.np_rng.bit_generator.state}

    def _restore_extra(self, path: Path, state: dict) -> None:
        self.buffer.load(path / BUFFER_FILE)
        self.np_rng.bit_generator.state = state["np_rng"]

    @classmethod
    def policy_runner(cls, policy: dict, perturb: str = "none", *, seed: int = 0, d: float | None = None,
                      num_envs: int = 8, threat: dict | None = None, attack: dict | None = None) -> JointEnvRunner:
        """A local JointEnvRunner acting with the policy's actors under ``perturb`` (a ``--perturb`` spec or one
        of the per-state ``ATTACKS``, with ``attack``: steps, step_size). The actors are the same network in
        MADDPG, M3DDPG and RMA3C, so a MADDPG config builds it for all three (an RMA3C policy is tested WITHOUT
        its own adversary unless that is the test perturbation). ``threat``: the threat model's settings over
        the policy's own (``envs.threat``)."""
        meta = policy["meta"]
        # the test noise is the training run's (the authors' preset: std 1.0); older policies: the defaults
        settings = {k: v for k, v in meta["settings"].items()
                    if k in ("hidden", "reward_mode", "episode_len", "noise_std", "noise_low", "noise_high",
                             *THREAT_SETTINGS)}
        settings.update(threat or {})
        settings["d"] = meta["settings"]["d"] if d is None else d
        settings["num_envs_per_env_runner"] = num_envs
        is_attack = perturb in ATTACKS
        cfg = MADDPGConfig.for_task(meta["task"], seed, "none" if is_attack else perturb, settings)
        runner = JointEnvRunner(config=cfg, worker_index=0)
        runner.set_policy_state({k: v for k, v in policy["state_dict"].items() if not k.startswith(CRITIC_PREFIX)})
        if is_attack:
            pol = JointPolicy(policy)
            runner.perturber = make_attack(perturb, float(cfg.d), runner.module.nets.budget, actor_logits=pol.logits,
                                           critic=pol.critic_q if pol.has_critics else None,
                                           generator=runner.generator, **(attack or {}))
        return runner

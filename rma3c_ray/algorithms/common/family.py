"""The plumbing every algorithm of the project shares, whatever its sampling and learning (MADDPG's replay
family and MAPPO alike): the link to its config, the family counters and metrics, env-runner restarts,
checkpoints (RLlib's plus the family state, the exported policy ``policy.pt`` and the integrity manifest) and
the policy runner that tests an exported policy.

``FamilyAlgorithm`` is a mixin in front of an RLlib Algorithm (``class MADDPG(FamilyAlgorithm, Algorithm)``,
``class MAPPO(FamilyAlgorithm, PPO)``); an algorithm fills in the hooks marked "hook" and keeps only what
differs."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Protocol

import numpy as np
from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE
from ray.rllib.utils.metrics import (ENV_RUNNER_RESULTS, EPISODE_RETURN_MEAN, NUM_ENV_STEPS_SAMPLED_LIFETIME,
                                     NUM_EPISODES)

from rma3c_ray.checkpoints import verified_copy, write_manifest
from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.chi_star import POLICY_FILE, save_policy

STATE_FILE = "family_state.json"
THREAT_SETTINGS = ("perturb_scope", "d_units", "attacked_agents")


class PolicyRunner(Protocol):
    """A trained policy acting in local env copies under a test perturbation (``FamilyAlgorithm.policy_runner``):
    the one interface evaluation uses, whatever the algorithm."""

    def episode_returns(self, episodes: int) -> np.ndarray:
        """Returns (sum over agents and steps, paper units) of ``episodes`` finished test episodes."""

    def stop(self) -> None: ...


class FamilyAlgorithm:
    # hook: the algorithm's AlgorithmConfig class, and the RL module whose inference state is the exported policy
    config_class: type
    POLICY_MODULE_ID: str

    def __init_subclass__(cls, **kwargs):
        # RLlib ties an algorithm and its config both ways: Algorithm.get_default_config() and the config's
        # algo_class. The import goes one way, algorithm -> config; the config learns its default algorithm
        # here, when the algorithm that declares it is defined (importing a config's package defines both).
        super().__init_subclass__(**kwargs)
        if "config_class" in cls.__dict__:
            cls.config_class._default_algo = (cls,)

    @classmethod
    def get_default_config(cls):
        return cls.config_class(cls)

    def setup_family(self, **extra_counters) -> None:
        """Call from ``setup`` after RLlib's own."""
        self.task_info = self.config.task_info()
        self.counters = {"env_steps": 0, "episodes": 0, "updates": 0, **extra_counters, "env_runner_restarts": 0}
        self._family_metrics: dict = {}

    # ------------------------------------------------------------------------------------- hooks
    def _sync_policy(self, env_runner_group=None, remote_worker_ids=None) -> None:
        """hook: the learner's current policy (inference part) to the env runners (all, or the given remote ones)."""
        raise NotImplementedError

    def export_settings(self) -> dict:
        """hook: the settings that rebuild this run's policy networks and envs (evaluation, w/ chi*); include
        ``threat_settings()``."""
        raise NotImplementedError

    def threat_settings(self) -> dict:
        """The threat model the run trained under (``envs.threat``): its tests default to it."""
        c = self.config
        return {k: getattr(c, k) for k in THREAT_SETTINGS}

    @classmethod
    def policy_runner(cls, policy: dict, perturb: str = "none", *, seed: int = 0, d: float | None = None,
                      num_envs: int = 8) -> PolicyRunner:
        """hook: a local runner acting with an exported policy (``load_policy``'s blob) under ``perturb``."""
        raise NotImplementedError

    def _save_extra(self, path: Path) -> dict:
        """hook: write what RLlib's checkpoint leaves out; returns extra entries of the family state file."""
        return {}

    def _restore_extra(self, path: Path, state: dict) -> None:
        """hook: read back what ``_save_extra`` wrote."""

    # ----------------------------------------------------------------------------------- metrics
    def _iteration_metrics(self, steps: int, updates: int, seconds: float, sample_seconds: float) -> dict:
        """Throughput and lifetime counters of one ``training_step`` (after the counters are updated)."""
        c = self.counters
        return {"env_steps": steps, "env_steps_lifetime": c["env_steps"], "episodes_lifetime": c["episodes"],
                "updates": updates, "updates_lifetime": c["updates"],
                "env_steps_per_s": steps / seconds if seconds > 0 else 0.0,
                "sample_steps_per_s": steps / sample_seconds if sample_seconds > 0 else 0.0,
                "env_runner_restarts": c["env_runner_restarts"]}

    def _episode_metrics(self, returns, agent_returns) -> dict:
        """Episode returns (paper units: sum over agents and steps) and per-agent means of the finished episodes."""
        if not len(returns):
            return {}
        rets = np.asarray(returns, np.float64)
        m = {"episodes": len(rets), "episode_return_mean": float(rets.mean()), "episode_return_std": float(rets.std()),
             "episode_returns": rets.tolist()}  # per episode, for exact windows (not an MLflow metric)
        for a, v in zip(self.task_info["agents"], np.asarray(agent_returns).mean(axis=0)):
            m[f"agent_return/{a}"] = float(v)
        return m

    def step(self):
        result = super().step()
        fam = dict(self._family_metrics)
        result["family"] = fam
        # RLlib's usual keys, where RLlib's own env-runner metrics leave them empty (the MADDPG family's runners
        # report through ``family``): Tune stoppers and schedulers read "env_runners/episode_return_mean"
        runners = result.setdefault(ENV_RUNNER_RESULTS, {})
        if EPISODE_RETURN_MEAN not in runners and "episode_return_mean" in fam:
            runners[EPISODE_RETURN_MEAN] = fam["episode_return_mean"]
            runners[NUM_EPISODES] = fam.get("episodes", 0)
        runners.setdefault(NUM_ENV_STEPS_SAMPLED_LIFETIME, self.counters["env_steps"])
        runners.setdefault("num_episodes_lifetime", self.counters["episodes"])
        return result

    # ---------------------------------------------------------------------------- fault tolerance
    def restore_env_runners(self, env_runner_group):
        """Restart crashed env runners (RLlib probes them) and give the restarted ones the current policy. RLlib's
        default restore also syncs connector states, which these runners do not need."""
        if env_runner_group is None:
            return []
        restored = env_runner_group.probe_unhealthy_env_runners()
        if restored:
            self.counters["env_runner_restarts"] += len(restored)
            self._sync_policy(env_runner_group, remote_worker_ids=restored)
        return restored

    # ------------------------------------------------------------------------------ checkpoints
    def _module_state(self, module_id: str, inference_only: bool = True) -> dict:
        """The learner's (inference-only) state of one RL module."""
        return self.learner_group.get_state(components=f"{COMPONENT_LEARNER}/{COMPONENT_RL_MODULE}/{module_id}",
                                            inference_only=inference_only)[COMPONENT_LEARNER][COMPONENT_RL_MODULE][module_id]

    def _policy_state(self) -> dict:
        """hook: what ``policy.pt`` holds: the inference state (what acts), plus what tests need."""
        return self._module_state(self.POLICY_MODULE_ID)

    def policy_meta(self) -> dict:
        """What ``policy.pt`` records next to the weights, to rebuild and check them."""
        c = self.config
        return {"algo": c.algo_name, "task": c.task, "obs_dims": self.task_info["obs_dims"], "seed": c.seed,
                "agents": self.task_info["agents"],
                "iteration": self.iteration, "settings": self.export_settings()}

    def save_to_path(self, path=None, *args, **kwargs):
        """RLlib's checkpoint (learner: modules, optimizers) plus what new-stack checkpoints leave out: the
        family state (counters, and ``_save_extra``), the exported policy and the integrity manifest."""
        path = super().save_to_path(path, *args, **kwargs)
        p = Path(path)
        extra = self._save_extra(p)
        state = {"counters": self.counters, **extra, "iteration": self.iteration, "task": self.config.task,
                 "algo": self.config.algo_name, "obs_dims": self.task_info["obs_dims"],
                 "act_dim": self.task_info["act_dim"]}
        tmp = p / (STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, p / STATE_FILE)
        save_policy(p / POLICY_FILE, self._policy_state(), self.policy_meta())
        write_manifest(p)  # last: a checkpoint without a valid manifest is never loaded
        return path

    def restore_from_path(self, path, *args, bind: dict | None = None, extras: tuple = (), **kwargs) -> dict:
        """Restore from a verified private copy of ``path`` (``checkpoints.verified_copy``: nothing is read
        from files that could change after the check). ``bind``: the run and iteration it must belong to.
        Returns the JSON files named in ``extras`` (the driver's own, ``RunDir.save``'s ``extra``) from that
        copy ({name: value}, the missing left out)."""
        with verified_copy(path, bind) as p:
            f = p / STATE_FILE
            if not f.is_file():
                raise UserError(f"{path} is not a {self.config.algo_name} checkpoint (no {STATE_FILE})")
            state = json.loads(f.read_text())
            if state["obs_dims"] != self.task_info["obs_dims"] or state["act_dim"] != self.task_info["act_dim"]:
                raise UserError(f"checkpoint {path} is from task {state['task']!r} (observation sizes "
                                f"{state['obs_dims']}), this run is on {self.config.task!r} "
                                f"({self.task_info['obs_dims']})")
            super().restore_from_path(str(p), *args, **kwargs)
            self._restore_extra(p, state)
            read = {n: json.loads((p / n).read_text()) for n in extras if (p / n).is_file()}
        self.counters.update(state["counters"])
        self._sync_policy()
        return read

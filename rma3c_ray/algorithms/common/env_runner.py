"""JointEnvRunner: an RLlib EnvRunner (a Ray actor when remote) that steps several copies of a task in
lockstep with every agent's actor, and, for RMA3C, every agent's adversary in the loop: at each step agent
i acts on o_i + d*tanh(chi_i(o_i)) (baselines: on their fixed perturbation), while the TRUE observations
go into the returned joint transitions. All agents and env copies go through the networks in one call.

The runner's RL module is the config's (``get_multi_rl_module_spec``, one module, built ``inference_only``):
any module with the family's ``act`` (see ``maddpg.module.JointModule``) and ``nets`` runs here.
As a PolicyRunner (``common.family``) it also tests an exported policy: ``episode_returns``."""

from __future__ import annotations

import os
import time

import numpy as np
import torch
from ray.rllib.core import COMPONENT_RL_MODULE
from ray.rllib.env.env_runner import EnvRunner
from ray.rllib.utils.checkpoints import Checkpointable
from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME

from rma3c_ray.algorithms.common.perturbers import build_perturber
from rma3c_ray.envs import MPETask
from rma3c_ray.errors import NumericalFault


class JointEnvRunner(EnvRunner, Checkpointable):
    def __init__(self, *, config, **kwargs):
        super().__init__(config=config, **kwargs)
        torch.set_num_threads(1)
        cfg = self.config
        info = cfg.task_info()
        self.agents = info["agents"]
        self.obs_dims = info["obs_dims"]
        self.n, self.obs_max, self.act_dim = len(self.agents), max(self.obs_dims), info["act_dim"]
        self.num_envs = int(cfg.num_envs_per_env_runner)
        self.envs = [MPETask(cfg.task, reward_mode=cfg.reward_mode, max_cycles=cfg.episode_len)
                     for _ in range(self.num_envs)]
        seed = int(cfg.seed or 0) * 1000 + 100 * int(self.worker_index or 0)
        self._seeds = [seed + i for i in range(self.num_envs)]
        self.generator = torch.Generator()
        self.generator.manual_seed(seed + 17)
        self._np_rng = np.random.default_rng(seed + 31)
        (self.module_id, spec), = cfg.get_multi_rl_module_spec(inference_only=True).rl_module_specs.items()
        self.module = spec.build()
        self.perturber = build_perturber(cfg, self.module.nets, rollouts=True)
        self.use_own_adversary = bool(cfg.has_adversary)  # evaluation switches it off
        self.d = float(cfg.d)
        # RMA3C's adversary_env_fraction: only the first k env copies act under the own adversary, the rest clean
        k = cfg.adversary_envs() if self.use_own_adversary else self.num_envs
        self.own_mask = None if k >= self.num_envs else (torch.arange(self.num_envs) < k).view(1, -1, 1)
        self._obs = None
        self._ep_returns = np.zeros((self.num_envs, self.n))
        self._ep_len = 0
        self._episodes_done = 0

    # --------------------------------------------------------------------------------- sampling
    def _stack(self, obs_dicts) -> np.ndarray:
        out = np.zeros((self.num_envs, self.n, self.obs_max), np.float32)
        for e, od in enumerate(obs_dicts):
            for i, a in enumerate(self.agents):
                o = od[a]
                out[e, i, : o.shape[0]] = o
        return out

    def _reset_all(self):
        seeds = self._seeds if self._episodes_done == 0 else [None] * self.num_envs
        self._obs = self._stack([env.reset(seed=s)[0] for env, s in zip(self.envs, seeds)])
        self._ep_returns[:] = 0.0
        self._ep_len = 0

    def sample(self, *, num_env_steps: int | None = None, explore: bool = True, random_actions: bool = False,
               **kwargs) -> dict:
        """Step all env copies for ``num_env_steps`` joint env steps in total (rounded up to whole vector
        steps). Returns joint transitions (true observations) and the finished episodes' returns."""
        steps = int(num_env_steps or self.config.steps_per_iteration)
        T = max(1, -(-steps // self.num_envs))
        E, n = self.num_envs, self.n
        rows = {"obs": np.empty((T, E, n, self.obs_max), np.float32),
                "actions": np.empty((T, E, n, self.act_dim), np.float32),
                "rewards": np.empty((T, E, n), np.float32),
                "next_obs": np.empty((T, E, n, self.obs_max), np.float32),
                "terminateds": np.zeros((T, E), np.float32)}
        finished = []
        t0 = time.perf_counter()
        if self._obs is None:
            self._reset_all()
        for t in range(T):
            obs = self._obs
            if random_actions:
                acts = self._np_rng.dirichlet(np.ones(self.act_dim), size=(E, n)).astype(np.float32)
            else:
                x = torch.from_numpy(obs).transpose(0, 1)  # (n, E, obs_max)
                a, _ = self.module.act(x, d=self.d, perturber=self.perturber, explore=explore,
                                       use_own_adversary=self.use_own_adversary, generator=self.generator,
                                       own_mask=self.own_mask)
                acts = a.transpose(0, 1).numpy()
            next_obs, rew = [], np.empty((E, n), np.float32)
            done = False
            for e, env in enumerate(self.envs):
                o2, r, term, trunc, _ = env.step({ag: acts[e, i] for i, ag in enumerate(self.agents)})
                next_obs.append(o2)
                rew[e] = [r[ag] for ag in self.agents]
                rows["terminateds"][t, e] = float(all(term.values()))
                done = done or all(trunc.values()) or all(term.values())
            nxt = self._stack(next_obs)
            if not (np.isfinite(nxt).all() and np.isfinite(rew).all()):
                raise NumericalFault(f"non-finite observation or reward from task {self.config.task!r} "
                                     f"after {self.num_env_steps_sampled_lifetime + t * E} env steps")
            rows["obs"][t], rows["actions"][t], rows["rewards"][t], rows["next_obs"][t] = obs, acts, rew, nxt
            self._ep_returns += rew
            self._ep_len += 1
            self._obs = nxt
            if done:  # all copies share the episode length, so they finish together
                for e in range(E):
                    finished.append({"return": float(self._ep_returns[e].sum()),
                                     "agent_returns": self._ep_returns[e].tolist(), "length": self._ep_len})
                self._episodes_done += E
                self._reset_all()
        n_steps = T * E
        self.num_env_steps_sampled_lifetime += n_steps
        flat = {k: v.reshape(T * E, *v.shape[2:]) for k, v in rows.items()}
        return {"transitions": flat, "episodes": finished, "env_steps": n_steps,
                "seconds": time.perf_counter() - t0, "worker_index": self.worker_index}

    def episode_returns(self, episodes: int) -> np.ndarray:
        """Returns (sum over agents and steps) of the next ``episodes`` finished episodes (whole vector steps)."""
        returns: list[float] = []
        while len(returns) < episodes:
            out = self.sample(num_env_steps=self.config.episode_len * self.num_envs)
            returns += [e["return"] for e in out["episodes"]]
        return np.array(returns[:episodes])

    # --------------------------------------------------------------------------------- RLlib API
    def assert_healthy(self):
        assert self.envs and self.module is not None, "JointEnvRunner has no envs or module"

    def get_spaces(self):
        return {self.module_id: (self.module.observation_space, self.module.action_space)}

    def get_metrics(self):
        return {}

    def set_policy_state(self, state: dict) -> None:
        """Load actor (+ adversary) weights, numpy or torch, keyed like the learner module's state dict."""
        self.module.set_state(state)

    def set_budget(self, d: float) -> bool:
        """The budget d of the own adversary from now on (RMA3C's budget ramp)."""
        self.d = float(d)
        return True

    def get_pid(self) -> int:
        return os.getpid()

    def get_state(self, components=None, *, not_components=None, **kwargs):
        state = {NUM_ENV_STEPS_SAMPLED_LIFETIME: self.num_env_steps_sampled_lifetime}
        if self._check_component(COMPONENT_RL_MODULE, components, not_components):
            state[COMPONENT_RL_MODULE] = {self.module_id: self.module.get_state()}
        return state

    def set_state(self, state):
        if COMPONENT_RL_MODULE in state:
            mods = state[COMPONENT_RL_MODULE]
            self.module.set_state(mods.get(self.module_id, mods))
        if NUM_ENV_STEPS_SAMPLED_LIFETIME in state:
            self.num_env_steps_sampled_lifetime = state[NUM_ENV_STEPS_SAMPLED_LIFETIME]

    def get_ctor_args_and_kwargs(self):
        return (), {"config": self.config}

    def stop(self):
        for env in self.envs:
            env.close()

"""A paper task as a PettingZoo ParallelEnv that drives an mpe2 world directly.

mpe2's own ``parallel_env`` steps an AEC env agent by agent through three wrappers; this class keeps the
same world, physics and observations but sets all agents' actions and steps the world once per call,
which is what a parallel API means and is several times cheaper.
"""

from __future__ import annotations

import functools
import types
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from rma3c_ray.envs.tasks import TaskSpec, get_task
from rma3c_ray.errors import UserError

REWARD_MODES = ("paper", "mpe2")
ACTION_MODES = ("soft", "discrete")
PHYSICS = ("original", "mpe2")


def _original_integrate_state(world, p_force) -> None:
    """The original MPE integration order (openai/multiagent-particle-envs core.py): damp and accelerate the
    velocity FIRST, then move with the new velocity (semi-implicit Euler). mpe2 moves with the previous
    velocity first, so there an action only shows in the position one step later."""
    for i, entity in enumerate(world.entities):
        if not entity.movable:
            continue
        entity.state.p_vel = entity.state.p_vel * (1 - world.damping)
        if p_force[i] is not None:
            entity.state.p_vel += (p_force[i] / entity.mass) * world.dt
        if entity.max_speed is not None:
            speed = np.sqrt(np.square(entity.state.p_vel[0]) + np.square(entity.state.p_vel[1]))
            if speed > entity.max_speed:
                entity.state.p_vel = entity.state.p_vel / speed * entity.max_speed
        entity.state.p_pos += entity.state.p_vel * world.dt


class MPETask(ParallelEnv):
    """One of the paper's tasks.

    reward_mode: ``paper`` (original MPE rewards, see ``rewards.py``) or ``mpe2`` (mpe2's rewards).
    physics: ``original`` (the original MPE integration order, the default with paper rewards) or ``mpe2``
    (mpe2's, the default with mpe2 rewards); see ``_original_integrate_state``.
    action_mode: ``soft`` (a probability-like 5-vector, e.g. a Gumbel-softmax sample, applied as a continuous
    force exactly as openai/maddpg does: u = accel * (a[2]-a[1], a[4]-a[3])), or ``discrete`` (an index).
    """

    metadata = {"name": "rma3c_mpe", "render_modes": [], "is_parallelizable": True}

    def __init__(self, task: str | TaskSpec = "cn", *, reward_mode: str = "paper", action_mode: str = "soft",
                 max_cycles: int = 25, n_agents: int | None = None, physics: str | None = None,
                 **mpe2_options: Any):
        self.spec = task if isinstance(task, TaskSpec) else get_task(task)
        if reward_mode not in REWARD_MODES:
            raise UserError(f"unknown reward mode {reward_mode!r}; choose one of: {', '.join(REWARD_MODES)}")
        if action_mode not in ACTION_MODES:
            raise UserError(f"unknown action mode {action_mode!r}; choose one of: {', '.join(ACTION_MODES)}")
        if not isinstance(max_cycles, int) or isinstance(max_cycles, bool) or max_cycles < 1:
            raise UserError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        physics = physics or ("original" if reward_mode == "paper" else "mpe2")
        if physics not in PHYSICS:
            raise UserError(f"unknown physics {physics!r}; choose one of: {', '.join(PHYSICS)}")
        self.reward_mode = reward_mode
        self.physics = physics
        self.action_mode = action_mode
        self.max_cycles = max_cycles
        try:
            self.raw = self.spec.make_raw(continuous_actions=action_mode == "soft", max_cycles=max_cycles,
                                          n_agents=n_agents, **mpe2_options)
        except TypeError as e:
            raise UserError(f"bad option for task '{self.spec.name}': {e}") from None
        self.world = self.raw.world
        if physics == "original":  # the instance attribute shadows World.integrate_state
            self.world.integrate_state = types.MethodType(_original_integrate_state, self.world)
        self.scenario = self.raw.scenario
        self.possible_agents = list(self.raw.possible_agents)
        self.agents: list[str] = []
        self._obs_spaces = dict(self.raw.observation_spaces)
        self._act_spaces = dict(self.raw.action_spaces)
        self._steps = 0

    # spaces: the same object every call (PettingZoo's API test checks identity)
    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_spaces[agent]

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Space:
        return self._act_spaces[agent]

    @property
    def num_agents(self) -> int:  # noqa: D102
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:  # noqa: D102
        return len(self.possible_agents)

    def _observe(self) -> dict[str, np.ndarray]:
        obs_fn, world = self.scenario.observation, self.world
        return {a.name: obs_fn(a, world).astype(np.float32) for a in world.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None and (not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)):
            raise UserError(f"seed must be an integer, got {seed!r}")
        self.raw.reset(seed=None if seed is None else int(seed))
        self.agents = self.possible_agents[:]
        self._steps = 0
        return self._observe(), {a: {} for a in self.agents}

    def _check_action(self, agent: str, action):
        space = self._act_spaces[agent]
        if self.action_mode == "soft":
            a = np.asarray(action).reshape(-1)
            if a.dtype.kind != "f":
                a = a.astype(np.float32)
            if a.shape != space.shape:
                raise ValueError(f"action for {agent} must have shape {space.shape}, got {a.shape}")
            return np.clip(a, 0.0, 1.0)  # what mpe2's ClipOutOfBoundsWrapper does
        a = int(action)
        if not 0 <= a < space.n:
            raise ValueError(f"action for {agent} must be in [0, {space.n}), got {a}")
        return a

    def _apply_actions(self) -> None:
        """mpe2's action routing (SimpleEnv._execute_world_step) without its reward computation."""
        raw, dim_p = self.raw, self.world.dim_p
        for i, agent in enumerate(self.world.agents):
            action = raw.current_actions[i]
            routed = []
            if agent.movable:
                mdim = dim_p * 2 + 1
                if raw.continuous_actions:
                    routed.append(action[0:mdim])
                    action = action[mdim:]
                else:
                    routed.append(action % mdim)
                    action //= mdim
            if not agent.silent:
                routed.append(action)
            raw._set_action(routed, agent, raw.action_spaces[agent.name])

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        raw = self.raw
        for i, name in enumerate(self.possible_agents):
            if name not in actions:
                raise ValueError(f"missing action for agent {name}")
            raw.current_actions[i] = self._check_action(name, actions[name])
        self._steps += 1
        if self.reward_mode == "paper":
            self._apply_actions()
            self.world.step()
            r = self.spec.paper_reward(self.world)
            rewards = {name: float(r[i]) for i, name in enumerate(self.possible_agents)}
        else:
            raw._execute_world_step()  # mpe2's own: actions, physics, mpe2 rewards
            rewards = {name: float(raw.rewards[name]) for name in self.possible_agents}
        obs = self._observe()
        done = self._steps >= self.max_cycles
        terminations = {a: False for a in self.agents}
        truncations = {a: done for a in self.agents}
        infos = {a: {} for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global state: the concatenation of all agents' true observations."""
        return np.concatenate(list(self._observe().values()))

    def close(self):
        pass

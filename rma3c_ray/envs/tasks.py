"""Registry of the paper's tasks (appendix "Environments"), each an mpe2 scenario."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable

from rma3c_ray.envs import rewards
from rma3c_ray.errors import UserError


@dataclass(frozen=True)
class TaskSpec:
    name: str
    title: str
    mpe2_module: str
    paper_reward: Callable
    cooperative: bool
    # keyword arguments for the mpe2 raw_env constructor
    mpe2_kwargs: dict = field(default_factory=dict)
    # name of the agent-count keyword of the mpe2 constructor (None: fixed agent count)
    agent_count_kwarg: str | None = None
    # (agent id, number of agents) -> the observation coordinates that carry no information in the task (constant
    # in every state by the scenario's layout); ``perturb_scope: informative`` leaves them unperturbed
    uninformative: Callable[[str, int], list[int]] = field(default=lambda agent, n: [])

    def make_raw(self, *, continuous_actions: bool, max_cycles: int, n_agents: int | None = None, **extra):
        module = importlib.import_module(f"mpe2.{self.mpe2_module}")
        kwargs = dict(self.mpe2_kwargs)
        kwargs.update(extra)
        if n_agents is not None:
            if self.agent_count_kwarg is None:
                raise UserError(f"task '{self.name}' has a fixed number of agents; drop n_agents")
            if not isinstance(n_agents, int) or isinstance(n_agents, bool) or n_agents < 2:
                raise UserError(f"n_agents must be an integer >= 2, got {n_agents!r}")
            kwargs[self.agent_count_kwarg] = n_agents
        return module.raw_env(continuous_actions=continuous_actions, max_cycles=max_cycles, **kwargs)


TASKS: dict[str, TaskSpec] = {}


def _spread_silent_comm(agent: str, n: int) -> list[int]:
    """simple_spread: [vel 2, pos 2, landmark offsets 2n, other offsets 2(n-1), other comm 2(n-1)]. Its agents
    are silent (``agent.silent = True``), so the last block, the others' communication, is always exactly 0."""
    start = 4 + 2 * n + 2 * (n - 1)
    return list(range(start, start + 2 * (n - 1)))


def _push_colors(agent: str, n: int) -> list[int]:
    """simple_push, good agent: [vel 2, goal offset 2, own colour 3, landmark offsets 4, landmark colours 6,
    other offset 2]. The landmark colours are fixed by the scenario, and the own colour's red channel is 0.25 for
    either goal; the adversary's observation has no colours."""
    return [] if agent.startswith("adversary") else [4, *range(11, 17)]


def _register(spec: TaskSpec) -> None:
    TASKS[spec.name] = spec


_register(TaskSpec("cn", "cooperative navigation (simple_spread, 3 agents)", "simple_spread_v3",
                   rewards.cooperative_navigation, True, {"N": 3}, "N", _spread_silent_comm))
_register(TaskSpec("cn4", "cooperative navigation, 4 agents", "simple_spread_v3",
                   rewards.cooperative_navigation, True, {"N": 4}, "N", _spread_silent_comm))
_register(TaskSpec("cn6", "cooperative navigation, 6 agents", "simple_spread_v3",
                   rewards.cooperative_navigation, True, {"N": 6}, "N", _spread_silent_comm))
_register(TaskSpec("et", "exchange target (simple_reference)", "simple_reference_v3",
                   rewards.exchange_target, True))
_register(TaskSpec("ka", "keep-away (simple_push)", "simple_push_v3", rewards.keep_away, False,
                   uninformative=_push_colors))
_register(TaskSpec("pd", "physical deception (simple_adversary, 2 good agents)", "simple_adversary_v3",
                   rewards.physical_deception, False, {"N": 2}))


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise UserError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}") from None

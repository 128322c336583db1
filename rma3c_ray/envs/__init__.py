"""The paper's environments: ``make_env(name, **options)`` is the one factory."""

from __future__ import annotations

from typing import Any

from rma3c_ray.envs.mpe import ACTION_MODES, REWARD_MODES, MPETask
from rma3c_ray.perturbation import (  # re-exported: make_env's perturbations
    AdversaryPerturbation,
    NoisePerturbation,
    Perturbation,
    PerturbSpec,
    check_budget,
    is_admissible,
    make_perturbation,
    parse_perturb,
    project_linf,
)
from rma3c_ray.envs.tasks import TASKS, TaskSpec, get_task
from rma3c_ray.envs.wrapper import PerturbedEnv

__all__ = [
    "ACTION_MODES", "REWARD_MODES", "TASKS", "AdversaryPerturbation", "MPETask", "NoisePerturbation",
    "Perturbation", "PerturbSpec", "check_budget", "PerturbedEnv", "TaskSpec", "get_task", "is_admissible", "make_env",
    "make_perturbation", "parse_perturb", "project_linf",
]


def make_env(
    name: str = "cn",
    *,
    reward_mode: str = "paper",
    action_mode: str = "soft",
    max_cycles: int = 25,
    n_agents: int | None = None,
    physics: str | None = None,
    perturb: str | Perturbation = "none",
    d: float = 1.0,
    noise_std: float = 0.5,
    noise_low: float = -1.0,
    noise_high: float = 1.0,
    adversary=None,
    perturbed_agents=None,
    budget_scale=None,
    **mpe2_options: Any,
) -> PerturbedEnv:
    """Build task ``name`` (see ``TASKS``) as a PettingZoo ParallelEnv wrapped for state perturbation.

    perturb: ``none`` | ``noise`` | ``adversary`` (with ``adversary=`` a callable) or a Perturbation object;
    d: the L-inf budget; noise_*: the truncated normal of "w/ N" (lambda, l, u); budget_scale: agent -> the
    threat model's per-coordinate scale b (``envs.threat``; radius d * b), None: the paper's (1 everywhere)."""
    env = MPETask(name, reward_mode=reward_mode, action_mode=action_mode, max_cycles=max_cycles,
                  n_agents=n_agents, physics=physics, **mpe2_options)
    if not isinstance(perturb, Perturbation):
        check_budget(d)  # also with perturb="none": a budget that is no budget is bad input, not ignored
        perturb = make_perturbation(perturb, d=d, std=noise_std, low=noise_low, high=noise_high,
                                    adversary=adversary, scale=budget_scale)
    return PerturbedEnv(env, perturb, perturbed_agents)

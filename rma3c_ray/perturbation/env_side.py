"""Env-side state perturbations (numpy, one call per env step): what ``PerturbedEnv`` applies to the agents'
observations. Every mode returns an admissible observation (``spec.project_linf``)."""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np
from scipy.special import ndtri

from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.noise import TruncatedNormal
from rma3c_ray.perturbation.spec import check_budget, project_linf


class Perturbation:
    """Maps the true observations of the perturbed agents to admissible perturbed observations. ``scale``
    (agent -> per-coordinate b, ``envs.threat.budget_scale``; None: 1 everywhere) makes coordinate j's radius
    d * b_j: the threat model's scope and units."""

    name = "none"
    d = 0.0
    scale: Mapping[str, np.ndarray] | None = None

    def radius(self, agent: str):
        """The admissible radius of ``agent``'s coordinates: d, or d * b (an array)."""
        if self.scale is None:
            return self.d
        return self.d * np.asarray(self.scale[agent], np.float64)

    def reset(self, seed: int | None) -> None:
        """Reseed any randomness (called on a seeded env reset)."""

    def __call__(self, obs: dict[str, np.ndarray], agents: list[str]) -> dict[str, np.ndarray]:
        return obs


class NoisePerturbation(Perturbation):
    """Random state noise "w/ N": rho = o + d * eps, eps ~ ``TruncatedNormal(std, low, high)`` per coordinate
    (defaults std 0.5, bounds [-1, 1], d 1.0: the paper's lambda, l, u), numpy side."""

    name = "noise"

    def __init__(self, d: float = 1.0, std: float = 0.5, low: float = -1.0, high: float = 1.0, scale=None):
        self.d = check_budget(d)
        self.scale = scale
        self.noise = TruncatedNormal(std, low, high)
        self.std, self.low, self.high = self.noise.std, self.noise.low, self.noise.high
        self._inside = self.noise.inside_unit_ball
        self.rng = np.random.default_rng()

    def reset(self, seed: int | None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng([int(seed), 0x5EED])

    def sample(self, size) -> np.ndarray:
        # rng.random + the affine map draws the same numbers as rng.uniform(Phi(l/std), Phi(u/std), size)
        return self.noise.from_uniform(self.rng.random(size), ndtri, np.clip)

    def __call__(self, obs, agents):
        sizes = [obs[a].size for a in agents]
        eps = self.sample(sum(sizes))  # one draw for all agents
        eps *= self.d
        out = dict(obs)
        start = 0
        for a, n in zip(agents, sizes):
            o = obs[a]
            e = eps[start:start + n].reshape(o.shape)
            if self.scale is not None:
                e = e * np.asarray(self.scale[a]).reshape(o.shape)
            rho = o + e.astype(np.float32)
            out[a] = rho if self._inside else project_linf(o, rho, self.radius(a))
            start += n
        return out


AdversaryFn = Callable[[str, np.ndarray], np.ndarray]


class AdversaryPerturbation(Perturbation):
    """A (learned) adversary: ``fn(agent_id, true_obs) -> delta`` or a mapping agent -> ``fn(true_obs)``.
    rho = project_linf(o, o + delta, d). RMA3C's adversaries output delta = d * tanh(chi(o)). An ``fn`` that
    also has ``deltas(obs, agents) -> {agent: delta}`` (``torch_perturber.EnvSideChiStar``) is called once per
    step for all agents (one network forward instead of one per agent)."""

    name = "adversary"

    def __init__(self, fn: AdversaryFn | Mapping[str, Callable[[np.ndarray], np.ndarray]], d: float = 1.0,
                 scale=None):
        self.d = check_budget(d)
        self.scale = scale
        if isinstance(fn, Mapping):
            table = dict(fn)
            self.fn = lambda agent, o: table[agent](o)
        elif callable(fn):
            self.fn = fn
        else:
            raise UserError("adversary must be a callable(agent_id, obs) or a mapping agent -> callable(obs)")
        self._all_agents = getattr(fn, "deltas", None)

    def __call__(self, obs, agents):
        if self._all_agents is not None:
            deltas = self._all_agents(obs, agents)
        else:
            deltas = {a: self.fn(a, obs[a]) for a in agents}
        out = dict(obs)
        for a in agents:
            o = obs[a]
            delta = np.asarray(deltas[a], dtype=np.float64).reshape(o.shape)
            out[a] = project_linf(o, o + delta, self.radius(a))
        return out


def make_perturbation(mode: str = "none", *, d: float = 1.0, std: float = 0.5, low: float = -1.0,
                      high: float = 1.0, adversary=None, scale=None) -> Perturbation:
    if mode == "none":
        return Perturbation()
    if mode == "noise":
        return NoisePerturbation(d=d, std=std, low=low, high=high, scale=scale)
    if mode == "adversary":
        if adversary is None:
            raise UserError("perturbation 'adversary' needs an adversary callable")
        return AdversaryPerturbation(adversary, d=d, scale=scale)
    raise UserError(f"unknown perturbation mode {mode!r} inside an env; choose one of: none, noise, adversary")

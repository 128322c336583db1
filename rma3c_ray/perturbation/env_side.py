"""Env-side state perturbations (numpy, one call per env step): what ``PerturbedEnv`` applies to the agents'
observations. Every mode returns an admissible observation (``spec.project_linf``)."""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np
from scipy.special import ndtr, ndtri

from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.spec import PERTURB_MODES, check_budget, project_linf


class Perturbation:
    """Maps the true observations of the perturbed agents to admissible perturbed observations."""

    name = "none"
    d = 0.0

    def reset(self, seed: int | None) -> None:
        """Reseed any randomness (called on a seeded env reset)."""

    def __call__(self, obs: dict[str, np.ndarray], agents: list[str]) -> dict[str, np.ndarray]:
        return obs


class NoisePerturbation(Perturbation):
    """Random state noise "w/ N": rho = o + d * eps, eps ~ N(0, std^2) truncated to [low, high] per coordinate
    (defaults std 0.5, bounds [-1, 1], d 1.0: the paper's lambda, l, u). Sampled by inverse CDF, exactly."""

    name = "noise"

    def __init__(self, d: float = 1.0, std: float = 0.5, low: float = -1.0, high: float = 1.0):
        self.d = check_budget(d)
        std, low, high = float(std), float(low), float(high)
        if not (np.isfinite(std) and std > 0):
            raise UserError(f"noise std (lambda) must be > 0, got {std}")
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise UserError(f"noise bounds need low < high, got [{low}, {high}]")
        self.std, self.low, self.high = std, low, high
        self._cdf_lo, self._cdf_hi = ndtr(low / std), ndtr(high / std)
        # with |l|, |u| <= 1 the noise d * eps already lies in the ball: no projection needed
        self._inside = max(abs(low), abs(high)) <= 1.0
        self.rng = np.random.default_rng()

    def reset(self, seed: int | None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng([int(seed), 0x5EED])

    def sample(self, size) -> np.ndarray:
        u = self.rng.uniform(self._cdf_lo, self._cdf_hi, size)
        return np.clip(self.std * ndtri(u), self.low, self.high)

    def __call__(self, obs, agents):
        sizes = [obs[a].size for a in agents]
        u = self.rng.uniform(self._cdf_lo, self._cdf_hi, sum(sizes))  # one draw for all agents
        eps = np.clip(self.std * ndtri(u), self.low, self.high)
        eps *= self.d
        out = dict(obs)
        start = 0
        for a, n in zip(agents, sizes):
            o = obs[a]
            rho = o + eps[start:start + n].astype(np.float32).reshape(o.shape)
            out[a] = rho if self._inside else project_linf(o, rho, self.d)
            start += n
        return out


AdversaryFn = Callable[[str, np.ndarray], np.ndarray]


class AdversaryPerturbation(Perturbation):
    """A (learned) adversary: ``fn(agent_id, true_obs) -> delta`` or a mapping agent -> ``fn(true_obs)``.
    rho = project_linf(o, o + delta, d). RMA3C's adversaries output delta = d * tanh(chi(o))."""

    name = "adversary"

    def __init__(self, fn: AdversaryFn | Mapping[str, Callable[[np.ndarray], np.ndarray]], d: float = 1.0):
        self.d = check_budget(d)
        if isinstance(fn, Mapping):
            table = dict(fn)
            self.fn = lambda agent, o: table[agent](o)
        elif callable(fn):
            self.fn = fn
        else:
            raise UserError("adversary must be a callable(agent_id, obs) or a mapping agent -> callable(obs)")

    def __call__(self, obs, agents):
        out = dict(obs)
        for a in agents:
            o = obs[a]
            delta = np.asarray(self.fn(a, o), dtype=np.float64).reshape(o.shape)
            out[a] = project_linf(o, o + delta, self.d)
        return out


def make_perturbation(mode: str = "none", *, d: float = 1.0, std: float = 0.5, low: float = -1.0,
                      high: float = 1.0, adversary=None) -> Perturbation:
    if mode == "none":
        return Perturbation()
    if mode == "noise":
        return NoisePerturbation(d=d, std=std, low=low, high=high)
    if mode == "adversary":
        if adversary is None:
            raise UserError("perturbation 'adversary' needs an adversary callable")
        return AdversaryPerturbation(adversary, d=d)
    raise UserError(f"unknown perturbation mode {mode!r}; choose one of: {', '.join(PERTURB_MODES)}")

"""State perturbation (paper section 3, Def. 3.1): the admissible set, the budget d and the ``--perturb`` spec.

The admissible perturbed set of agent i at true observation o_i is the L-inf ball
P_i(o_i) = {rho : ||rho - o_i||_inf <= d}; it always contains o_i. ``project_linf`` is the one place that
defines it: it maps any proposal to the closest admissible point (coordinate-wise clipping is the Euclidean
projection onto a box). ``check_budget`` is the one validation of d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rma3c_ray.errors import UserError


def project_linf(true_obs: np.ndarray, proposal: np.ndarray, d: float) -> np.ndarray:
    """Project ``proposal`` onto P(true_obs) = {rho : ||rho - true_obs||_inf <= d}."""
    true_obs = np.asarray(true_obs)
    return (true_obs + np.clip(np.asarray(proposal) - true_obs, -d, d)).astype(true_obs.dtype, copy=False)


def is_admissible(true_obs: np.ndarray, rho: np.ndarray, d: float, atol: float = 1e-6) -> bool:
    """True when rho lies in P(true_obs) (up to ``atol`` for float32 rounding)."""
    return bool(np.all(np.abs(np.asarray(rho, np.float64) - np.asarray(true_obs, np.float64)) <= d + atol))


MAX_BUDGET = 1e6


def check_budget(d) -> float:
    """The one validation of the budget d (every layer calls this): a finite number in [0, MAX_BUDGET], not
    a bool (``true`` in a YAML file is no budget). Returns it as a float; anything else is a UserError."""
    if isinstance(d, (bool, np.bool_)):
        raise UserError(f"perturbation budget d must be a number, got {d!r}")
    try:
        d = float(d)
    except (TypeError, ValueError):
        raise UserError(f"perturbation budget d must be a number, got {d!r}") from None
    if not np.isfinite(d) or d < 0:
        raise UserError(f"perturbation budget d must be finite and >= 0, got {d}")
    if d > MAX_BUDGET:  # o + d * noise would overflow float32 observations long before 3.4e38
        raise UserError(f"perturbation budget d must be <= {MAX_BUDGET:g} (observations are float32 of order 1; "
                        f"the paper uses d <= 2), got {d:g}")
    return d


def ramped_budget(d: float, episodes: int, ramp_episodes: int) -> float:
    """A budget ramp (RMA3C's ``d_ramp_episodes``): d_t = d * min(1, episodes / ramp_episodes), so the
    adversary's admissible ball grows from {o} to its full radius; ramp_episodes <= 0: d from the start."""
    if ramp_episodes <= 0:
        return float(d)
    return float(d) * min(1.0, max(0, episodes) / ramp_episodes)


@dataclass(frozen=True)
class PerturbSpec:
    """A parsed ``--perturb`` value: mode ``none`` / ``noise`` / ``adversary`` / ``noise+adversary`` (the last two
    with a chi* source: a checkpoint reference, or ``random[:seed]``)."""

    mode: str
    source: str | None = None

    def __str__(self) -> str:
        return self.mode if self.source is None else f"{self.mode}:{self.source}"

    @property
    def uses_adversary(self) -> bool:
        return self.mode in ADVERSARY_MODES

    @property
    def random_seed(self) -> int | None:
        """The seed of ``adversary:random[:seed]`` (a freshly initialised, frozen adversary); None otherwise."""
        if not self.uses_adversary or not (self.source == RANDOM or self.source.startswith(RANDOM + ":")):
            return None
        return int(self.source.partition(":")[2] or 0)


# noise+adversary: noise first, then the adversary on the noised observation (the authors' "RMA3C w/ N":
# their action() adds the truncated-normal noise and then applies the agent's own adversary to the result)
PERTURB_MODES = ("none", "noise", "adversary", "noise+adversary")
ADVERSARY_MODES = ("adversary", "noise+adversary")
# adversary:random[:seed]: what the authors' "w/ chi*" baselines most likely faced (docs/algorithms.md, chi* baselines)
RANDOM = "random"


def parse_perturb(text: str) -> PerturbSpec:
    """Parse ``none``, ``noise``, ``adversary:<source>`` or ``noise+adversary:<source>``; a source is a checkpoint
    or run reference, or ``random[:seed]`` (seed an integer >= 0; a checkpoint directory named "random" is
    given as ``./random``)."""
    if not isinstance(text, str):
        raise UserError(f"perturbation must be a string, got {text!r}")
    mode, _, source = text.partition(":")
    if mode not in PERTURB_MODES:
        raise UserError(f"unknown perturbation {text!r}; use none, noise, adversary:<checkpoint> or "
                        f"noise+adversary:<checkpoint> (a checkpoint may be random[:seed])")
    if mode in ADVERSARY_MODES and not source:
        raise UserError(f"perturbation {mode!r} needs a source: {mode}:<RMA3C checkpoint or run id> or "
                        f"{mode}:random[:seed]")
    if mode not in ADVERSARY_MODES and source:
        raise UserError(f"perturbation {mode!r} takes no argument, got {text!r}")
    if source == RANDOM or source.startswith(RANDOM + ":"):
        seed = source.partition(":")[2]
        if seed and not (seed.isascii() and seed.isdigit() and int(seed) < 2**32):
            raise UserError(f"{mode}:random:<seed> needs an integer seed in [0, 2**32), got {seed!r}")
    return PerturbSpec(mode, source or None)

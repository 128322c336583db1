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


@dataclass(frozen=True)
class PerturbSpec:
    """A parsed ``--perturb`` value: mode ``none`` / ``noise`` / ``adversary`` (+ a checkpoint reference)."""

    mode: str
    source: str | None = None

    def __str__(self) -> str:
        return self.mode if self.source is None else f"{self.mode}:{self.source}"


PERTURB_MODES = ("none", "noise", "adversary")


def parse_perturb(text: str) -> PerturbSpec:
    """Parse ``none``, ``noise`` or ``adversary:<checkpoint or run>``."""
    if not isinstance(text, str):
        raise UserError(f"perturbation must be a string, got {text!r}")
    mode, _, source = text.partition(":")
    if mode not in PERTURB_MODES:
        raise UserError(f"unknown perturbation {text!r}; use none, noise or adversary:<checkpoint>")
    if mode == "adversary" and not source:
        raise UserError("perturbation 'adversary' needs a source: adversary:<RMA3C checkpoint or run id>")
    if mode != "adversary" and source:
        raise UserError(f"perturbation {mode!r} takes no argument, got {text!r}")
    return PerturbSpec(mode, source or None)

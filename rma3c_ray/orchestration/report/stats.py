"""Statistics of a sweep report, as pure functions of arrays (no MLflow, no files).

Conventions (the report states them too):

* a *seed value* is one trial run's number (its training return or its test mean over all test episodes);
  a table cell is the mean of the seed values, ``± std_seeds`` (sample std, ddof=1, of the seed values);
* ``std_episodes`` is the std over *all* test episodes of all seeds, pooled from each seed's mean, its
  episode std and its episode count (``evaluate_protocol`` reports population stds, ddof=0);
* confidence intervals are percentile bootstraps over seeds (``scipy.stats.bootstrap``, fixed seed);
  with fewer than two seeds there is no interval (``None``, shown as "n/a");
* probability of improvement ``P(X_a > X_b)`` is the Mann-Whitney statistic over all seed pairs
  (ties count 1/2), with a two-sample bootstrap interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

CONFIDENCE = 0.95
BOOTSTRAP_SEED = 12345
N_RESAMPLES = 9999


def _arr(x: Sequence[float]) -> np.ndarray:
    a = np.asarray(x, dtype=float).ravel()
    return a[np.isfinite(a)]


def seed_summary(values: Sequence[float]) -> dict:
    """Mean, sample std (ddof=1; NaN with fewer than two values) and count of finite seed values."""
    a = _arr(values)
    n = int(a.size)
    mean = float(a.mean()) if n else math.nan
    std = float(a.std(ddof=1)) if n >= 2 else math.nan
    return {"mean": mean, "std": std, "n": n}


def pooled_std(means: Sequence[float], stds: Sequence[float], counts: Sequence[float] | None = None,
               ddof: int = 0) -> float:
    """Std over the union of groups (seeds) of samples, from each group's mean, std and size.

    ``stds`` were computed with ``ddof`` (0: population std, as ``np.std``); the result uses the same
    ``ddof`` over all samples together. ``counts=None`` means equal group sizes (then, for ``ddof=0``,
    the size does not matter). Total sum of squares = sum_i s_i^2 (n_i - ddof) + sum_i n_i (m_i - M)^2.
    """
    m = np.asarray(means, dtype=float).ravel()
    s = np.asarray(stds, dtype=float).ravel()
    if m.size != s.size:
        raise ValueError("means and stds differ in length")
    if counts is None:
        if ddof != 0:
            raise ValueError("counts are needed when ddof != 0")
        n = np.ones_like(m)
    else:
        n = np.asarray(counts, dtype=float).ravel()
        if n.size != m.size:
            raise ValueError("counts and means differ in length")
    if m.size == 0 or not (np.all(np.isfinite(m)) and np.all(np.isfinite(s)) and np.all(np.isfinite(n))):
        return math.nan
    if np.any(n <= 0) or np.any(s < 0):
        return math.nan
    total = n.sum()
    if total - ddof <= 0:
        return math.nan
    grand = float((n * m).sum() / total)
    ss = float((s ** 2 * (n - ddof)).sum() + (n * (m - grand) ** 2).sum())
    return math.sqrt(max(ss, 0.0) / (total - ddof))


def relative_improvement(r_new: float, r_base: float) -> float:
    """(r_new - r_base) / |r_base| * 100, in percent (returns are usually negative). NaN if r_base is 0."""
    if not (math.isfinite(r_new) and math.isfinite(r_base)) or r_base == 0:
        return math.nan
    return (r_new - r_base) / abs(r_base) * 100.0


def _prob_improvement_nd(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    y = np.moveaxis(np.asarray(y, dtype=float), axis, -1)
    gt = (x[..., :, None] > y[..., None, :]).astype(float)
    eq = (x[..., :, None] == y[..., None, :]).astype(float)
    return (gt + 0.5 * eq).mean(axis=(-2, -1))


def prob_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) over all pairs (x_i, y_j), ties count 1/2 (= Mann-Whitney U / (n m)). NaN if a side is empty."""
    a, b = _arr(x), _arr(y)
    if a.size == 0 or b.size == 0:
        return math.nan
    return float(_prob_improvement_nd(a, b))


def _ci(res) -> tuple[float, float] | None:
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    return lo, hi


def bootstrap_mean_ci(values: Sequence[float], confidence: float = CONFIDENCE, seed: int = BOOTSTRAP_SEED,
                      n_resamples: int = N_RESAMPLES) -> tuple[float, float] | None:
    """Percentile-bootstrap interval of the mean over seeds; None with fewer than two seeds."""
    a = _arr(values)
    if a.size < 2:
        return None
    if np.all(a == a[0]):  # every resample has the same mean
        return float(a[0]), float(a[0])
    from scipy.stats import bootstrap

    res = bootstrap((a,), np.mean, n_resamples=n_resamples, confidence_level=confidence, method="percentile",
                    vectorized=True, axis=-1, rng=np.random.default_rng(seed))
    return _ci(res)


def bootstrap_prob_improvement_ci(x: Sequence[float], y: Sequence[float], confidence: float = CONFIDENCE,
                                  seed: int = BOOTSTRAP_SEED, n_resamples: int = N_RESAMPLES
                                  ) -> tuple[float, float] | None:
    """Percentile-bootstrap interval of P(X > Y), seeds of X and Y resampled independently.

    None when either side has fewer than two seeds."""
    a, b = _arr(x), _arr(y)
    if a.size < 2 or b.size < 2:
        return None
    from scipy.stats import bootstrap

    res = bootstrap((a, b), _prob_improvement_nd, n_resamples=n_resamples, confidence_level=confidence,
                    method="percentile", vectorized=True, paired=False, axis=-1,
                    rng=np.random.default_rng(seed))
    return _ci(res)


def t_band(values: np.ndarray, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over axis 0 and a Student-t interval of the mean (rows = seeds); band = mean with < 2 rows."""
    v = np.asarray(values, dtype=float)
    mean = v.mean(axis=0)
    n = v.shape[0]
    if n < 2:
        return mean, mean.copy(), mean.copy()
    from scipy.stats import t

    half = t.ppf(0.5 + confidence / 2, n - 1) * v.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half

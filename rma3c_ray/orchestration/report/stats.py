"""Statistics of a sweep report, as pure functions of arrays (no MLflow, no files).

Conventions (the report states them too):

* a *seed value* is one trial run's number (its training return or its test mean over all test episodes);
  a table cell is the mean of the seed values, ``± std_seeds`` (sample std, ddof=1, of the seed values);
* ``std_episodes`` is the std over *all* test episodes of all seeds, pooled from each seed's mean, its
  episode std and its episode count (``evaluate_protocol`` reports population stds, ddof=0);
* the 95% interval of a mean over seeds is Student's t, mean ± t(0.975, n-1) s / sqrt(n); with fewer than
  two seeds there is none (``None``, shown as "n=1"). Not a percentile bootstrap: on 3-5 seeds it covers 72-84%
  instead of 95% (issue 31) and is about 0.6 of the t interval's width; Agarwal et al. 2021 (rliable) keep
  bootstraps for aggregates over many runs and tasks (IQM), not for a mean of 5 seeds;
* a difference of two methods' means: Welch's interval (unequal variances, Welch-Satterthwaite df; Welch
  1947) and an exact two-sided permutation p-value (every split of the pooled seeds when there are at most
  ``EXACT_SPLITS`` of them, e.g. C(10, 5) = 252; beyond that the exact Mann-Whitney U test);
* probability of improvement ``P(X_a > X_b)`` is the Mann-Whitney statistic over all seed pairs
  (ties count 1/2), with a two-sample bootstrap interval (descriptive: it is [1, 1] whenever the seeds do not
  overlap, which is why the permutation p-value stands beside it);
* the margin over the MADDPG / stand-still mixture: :func:`mixture_margin`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import combinations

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
    """Percentile-bootstrap interval of the mean over seeds; None with fewer than two seeds. Not for a table's
    mean over a few seeds (too narrow there: :func:`t_interval`); kept for aggregates over many runs or tasks
    (IQM-style, Agarwal et al. 2021)."""
    a = _arr(values)
    if a.size < 2:
        return None
    if np.all(a == a[0]):  # every resample has the same mean
        return float(a[0]), float(a[0])
    from scipy.stats import bootstrap  # deferred: SciPy is slow to import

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
    from scipy.stats import bootstrap  # deferred: SciPy is slow to import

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
    from scipy.stats import t  # deferred: SciPy is slow to import

    half = t.ppf(0.5 + confidence / 2, n - 1) * v.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


# ------------------------------------------------------------------------------ Student t and Welch

EXACT_SPLITS = 200_000  # permutation test: enumerate every split up to this many (C(20, 10) = 184756)


def t_quantile(df: float, confidence: float = CONFIDENCE) -> float:
    """The two-sided Student t critical value t(0.5 + confidence / 2, df)."""
    from scipy.stats import t  # deferred: SciPy is slow to import

    return float(t.ppf(0.5 + confidence / 2, df))


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float] | None:
    """Student-t interval of the mean over seeds: mean ± t(0.975, n-1) s / sqrt(n), s the sample std (ddof=1).
    None with fewer than two seeds (no spread to estimate); a point when all seeds agree."""
    a = _arr(values)
    n = a.size
    if n < 2:
        return None
    m, s = float(a.mean()), float(a.std(ddof=1))
    half = t_quantile(n - 1, confidence) * s / math.sqrt(n)
    return m - half, m + half


def welch_df(components: Sequence[tuple[float, float]]) -> float:
    """Welch-Satterthwaite degrees of freedom of a sum of independent variance estimates: (sum v)^2 /
    sum(v^2 / df), each ``(v, df)`` a squared standard error and its degrees of freedom (Welch 1947). NaN when
    every v is 0; components with v = 0 add nothing."""
    total = sum(v for v, _ in components)
    if not total > 0:
        return math.nan
    denom = 0.0
    for v, df in components:
        if v > 0:
            if not df > 0:
                return math.nan
            denom += v * v / df
    return total * total / denom


def _t_result(est: float, components: list, confidence: float) -> dict:
    """Estimate ``est`` with standard error sqrt(sum v) and Welch-Satterthwaite df: interval, t, two-sided p."""
    var = sum(v for v, _ in components)
    se = math.sqrt(var)
    if se == 0:  # no spread on either side: the difference is what it is
        return {"estimate": est, "se": 0.0, "df": math.nan, "ci": (est, est), "t": math.nan,
                "p": 1.0 if est == 0 else 0.0}
    from scipy.stats import t  # deferred: SciPy is slow to import

    df = welch_df(components)
    half = t_quantile(df, confidence) * se
    tt = est / se
    return {"estimate": est, "se": se, "df": df, "ci": (est - half, est + half), "t": tt,
            "p": float(2 * t.sf(abs(tt), df))}


def welch_from_summary(mean_x: float, std_x: float, n_x: int, mean_y: float, std_y: float, n_y: int,
                       confidence: float = CONFIDENCE) -> dict:
    """Welch's test of mean_x - mean_y from two samples' means, sample stds and sizes (each n >= 2): the
    difference, its standard error sqrt(s_x^2/n_x + s_y^2/n_y), Welch-Satterthwaite df, the t interval, the t
    statistic and a two-sided p-value. For comparing with a published mean ± std over its n runs."""
    for n in (n_x, n_y):
        if not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError(f"Welch's test needs at least 2 values on each side, got n = {n!r}")
    for s in (std_x, std_y):
        if not (math.isfinite(s) and s >= 0):
            raise ValueError(f"a std must be finite and >= 0, got {s!r}")
    comps = [(std_x ** 2 / n_x, n_x - 1), (std_y ** 2 / n_y, n_y - 1)]
    r = _t_result(float(mean_x - mean_y), comps, confidence)
    r["diff"] = r.pop("estimate")
    return r


def welch_interval(x: Sequence[float], y: Sequence[float], confidence: float = CONFIDENCE) -> dict | None:
    """Welch's interval of mean(x) - mean(y) over seeds (see :func:`welch_from_summary`); None when a side has
    fewer than two seeds."""
    a, b = _arr(x), _arr(y)
    if a.size < 2 or b.size < 2:
        return None
    return welch_from_summary(float(a.mean()), float(a.std(ddof=1)), int(a.size), float(b.mean()),
                              float(b.std(ddof=1)), int(b.size), confidence)


def permutation_test(x: Sequence[float], y: Sequence[float], max_splits: int = EXACT_SPLITS) -> dict | None:
    """Two-sided p-value of "x and y come from one distribution" on the difference of means.

    With at most ``max_splits`` splits of the pooled values into groups of len(x) and len(y), every split is
    enumerated (an exact permutation test; the observed split counts, so p >= 1 / splits; 5 vs 5 seeds: 252
    splits, p >= 2/252 = 0.0079 two-sided). Beyond that, scipy's exact Mann-Whitney U test (ranks). Returns
    {"p", "method", "splits"}; None when a side is empty."""
    a, b = _arr(x), _arr(y)
    n, m = a.size, b.size
    if n == 0 or m == 0:
        return None
    splits = math.comb(n + m, n)
    if splits > max_splits:
        from scipy.stats import mannwhitneyu  # deferred: SciPy is slow to import

        p = float(mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue)
        return {"p": p, "method": "exact Mann-Whitney U", "splits": None}
    z = np.concatenate([a, b])
    idx = np.fromiter((i for c in combinations(range(n + m), n) for i in c), dtype=np.int64,
                      count=splits * n).reshape(splits, n)
    sum_x = z[idx].sum(axis=1)
    diffs = sum_x / n - (z.sum() - sum_x) / m
    obs = a.mean() - b.mean()
    tol = 1e-9 * max(1.0, float(np.abs(z).max()))  # the observed split itself, up to rounding
    p = float(np.count_nonzero(np.abs(diffs) >= abs(obs) - tol)) / splits
    return {"p": p, "method": "exact permutation", "splits": splits}


# ------------------------------------------------------------------------------ the mixture reference

def mixture_line(c: float, clean_p: float, worst_p: float, still: float) -> float:
    """Worst-case return of the team that flips one coin per episode (stand still with probability t, else play
    policy P) at clean return ``c``: clean (1-t) C_P + t S and worst case (1-t) W_P + t S (no attack moves a team
    that reads nothing), so L(c) = W_P + (C_P - c) / (C_P - S) (S - W_P). Meaningful for S <= c <= C_P."""
    return worst_p + (clean_p - c) / (clean_p - still) * (still - worst_p)


def mixture_margin(clean_m: Sequence[float], worst_m: Sequence[float], clean_p: Sequence[float],
                   worst_p: Sequence[float], still: float, still_se: float = 0.0, still_df: float = math.inf,
                   confidence: float = CONFIDENCE) -> dict | None:
    """Margin of a method over the mixture of P (MADDPG) and standing still: W_m - L(C_m), with an interval.

    ``clean_m``, ``worst_m``: the method's per-seed clean and worst-case returns (paired by seed);
    ``clean_p``, ``worst_p``: P's (paired by seed); ``still``: the stand-still return S, ``still_se`` its standard
    error (episode std / sqrt(episodes)) with ``still_df`` degrees of freedom.

    Where the method's mean clean return C_m lies decides what it is compared with (``case``):
      * ``segment`` (S <= C_m <= C_P): margin = mean_i [w_i - L(c_i)] = W_m - L(C_m) (L is linear in c), L from
        P's means. Its variance adds three independent parts, each a squared standard error with its df:
        the spread of the method's per-seed margins w_i - L(c_i) (var / n, n - 1); the spread of the line
        value at C_m taken from each P seed alone, l_j = L(C_m; C_P,j, W_P,j, S) (var / k, k - 1; the formula
        is used for every seed, also where C_m passes one seed's C_P,j); and S's, (dL/dS)^2 se_S^2 with
        dL/dS = (C_P - C_m)(C_P - W_P) / (C_P - S)^2. The interval is margin ± t(0.975, df) se with
        Welch-Satterthwaite df (Welch 1947), as for a difference of two means;
      * ``above_p`` (C_m > C_P): no coin flip reaches that clean return; the margin is W_m - W_P, Welch's
        interval (the method is cleaner than P, and this says whether it is also more robust);
      * ``below_still`` (C_m < S): worse clean than standing still; the margin is W_m - S (S's se and df);
      * ``no_segment`` (C_P <= S): P is no better clean than standing still; margin None.
    A method is robust beyond the coin flip when the interval lies above 0. None when a side has no seed."""
    cm, wm = np.asarray(clean_m, dtype=float).ravel(), np.asarray(worst_m, dtype=float).ravel()
    cp, wp = np.asarray(clean_p, dtype=float).ravel(), np.asarray(worst_p, dtype=float).ravel()
    if cm.size != wm.size or cp.size != wp.size:
        raise ValueError("clean and worst-case values must be paired by seed (same lengths)")
    if not (np.all(np.isfinite(cm)) and np.all(np.isfinite(wm)) and np.all(np.isfinite(cp))
            and np.all(np.isfinite(wp)) and math.isfinite(still)):
        raise ValueError("clean, worst-case and stand-still returns must be finite")
    if cm.size == 0 or cp.size == 0:
        return None
    n, k = cm.size, cp.size
    c_m, w_m, c_p, w_p = float(cm.mean()), float(wm.mean()), float(cp.mean()), float(wp.mean())
    base = {"clean": c_m, "worst": w_m, "clean_ref": c_p, "worst_ref": w_p, "still": still, "n": n, "n_ref": k}

    def var_over_n(v):
        return (float(np.var(v, ddof=1)) / v.size, v.size - 1) if v.size >= 2 else None

    def result(case, line, margin, comps):
        out = dict(base, case=case, line=line, margin=margin, se=math.nan, df=math.nan, ci=None)
        if any(c is None for c in comps):  # a side with one seed: no spread to estimate, no interval
            return out
        r = _t_result(margin, comps, confidence)
        return dict(out, se=r["se"], df=r["df"], ci=r["ci"])

    s_comp = (still_se ** 2, still_df)
    if not c_p > still:
        return dict(base, case="no_segment", line=math.nan, margin=None, se=math.nan, df=math.nan, ci=None)
    if c_m > c_p:
        return result("above_p", w_p, w_m - w_p, [var_over_n(wm), var_over_n(wp)])
    if c_m < still:
        return result("below_still", still, w_m - still, [var_over_n(wm), s_comp])
    line = mixture_line(c_m, c_p, w_p, still)
    per_seed = wm - np.array([mixture_line(c, c_p, w_p, still) for c in cm])
    lines = np.array([mixture_line(c_m, a, b, still) for a, b in zip(cp, wp)])
    dl_ds = (c_p - c_m) * (c_p - w_p) / (c_p - still) ** 2
    return result("segment", line, float(per_seed.mean()),
                  [var_over_n(per_seed), var_over_n(lines), (dl_ds ** 2 * still_se ** 2, still_df)])

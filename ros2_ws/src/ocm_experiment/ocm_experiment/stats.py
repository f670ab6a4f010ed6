"""Statistics for the verdicts: Welch's t-test and a bootstrap CI, plus the verdict rule.

A claim has the form "method A has a *smaller* learning time than method B". With per-seed
samples ``a`` and ``b``:

- effect = ``mean(b) - mean(a)`` (episodes saved) and relative improvement
  ``(mean(b) - mean(a)) / mean(b)`` (the paper's percentages are this number);
- Welch's two-sided t-test (``scipy.stats.ttest_ind(equal_var=False)``);
- a percentile bootstrap CI (``BOOTSTRAP_RESAMPLES`` resamples, each group resampled with
  replacement independently) of the difference and of the relative improvement.

Verdict rule (:func:`verdict`): "reproduces" when the observed direction agrees with the claim,
Welch's p < ``ALPHA`` and the bootstrap CI of the difference excludes 0; otherwise "does not
reproduce". With fewer than 2 samples in a group no test is possible ("cannot test"); with
fewer seeds than the paper's 5 the verdict carries a note.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import math
import warnings

import numpy as np
from scipy import stats as sps

ALPHA = 0.05
"""Significance level of the two-sided Welch test."""

BOOTSTRAP_RESAMPLES = 10_000
"""Bootstrap resamples for the confidence intervals."""

CI_LEVEL = 0.95
"""Confidence level of the bootstrap intervals."""

PAPER_RUNS = 5
"""Runs per cell in the paper."""


def mean_std(x) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof=1; 0 for a single value; nan if empty)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def welch(a, b) -> tuple[float, float]:
    """Welch's t statistic and two-sided p-value of ``mean(a) != mean(b)``.

    Equal constant samples give (0, 1); different constant samples give (+-inf, 0).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.size < 2 or b.size < 2:
        return math.nan, math.nan
    if a.std() == 0 and b.std() == 0:
        if a.mean() == b.mean():
            return 0.0, 1.0
        return math.copysign(math.inf, a.mean() - b.mean()), 0.0
    with warnings.catch_warnings():  # near-identical samples: scipy warns, result is fine
        warnings.simplefilter('ignore', RuntimeWarning)
        res = sps.ttest_ind(a, b, equal_var=False)
    return float(res.statistic), float(res.pvalue)


def bootstrap_ci(a, b, resamples: int = BOOTSTRAP_RESAMPLES, level: float = CI_LEVEL,
                 seed: int = 0) -> tuple[tuple[float, float], tuple[float, float]]:
    """Percentile bootstrap CIs of ``mean(b) - mean(a)`` and ``(mean(b)-mean(a))/mean(b)``.

    Deterministic for a given ``seed``. Relative bounds are nan if a resampled mean(b) is 0.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.size == 0 or b.size == 0:
        nan2 = (math.nan, math.nan)
        return nan2, nan2
    rng = np.random.default_rng(seed)
    ma = a[rng.integers(0, a.size, size=(resamples, a.size))].mean(axis=1)
    mb = b[rng.integers(0, b.size, size=(resamples, b.size))].mean(axis=1)
    diff = mb - ma
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    d_lo, d_hi = np.percentile(diff, q)
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = diff / mb
    if np.all(np.isfinite(rel)):
        r_lo, r_hi = np.percentile(rel, q)
    else:
        r_lo = r_hi = math.nan
    return (float(d_lo), float(d_hi)), (float(r_lo), float(r_hi))


@dataclass
class Comparison:
    """Outcome of testing "A has a smaller value than B" on per-seed samples."""

    n_a: int
    """Samples (seeds) of A."""
    n_b: int
    """Samples (seeds) of B."""
    mean_a: float
    """Mean of A."""
    mean_b: float
    """Mean of B."""
    diff: float
    """``mean_b - mean_a`` (positive = A smaller = claim direction)."""
    rel: float
    """``diff / mean_b`` (the paper's "improvement" percentage, as a fraction)."""
    t: float
    """Welch's t statistic of A against B."""
    p: float
    """Two-sided Welch p-value."""
    ci_diff: tuple[float, float]
    """Bootstrap CI of ``diff``."""
    ci_rel: tuple[float, float]
    """Bootstrap CI of ``rel``."""
    direction_agrees: bool
    """Observed ``mean_a < mean_b``."""
    direction: str
    """'agrees', 'opposite' or 'none' (equal means)."""
    verdict: str
    """'reproduces', 'does not reproduce' or 'cannot test'."""
    note: str
    """Plain explanation of the verdict (significance, seed count)."""

    def as_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)


def compare_smaller(a, b, alpha: float = ALPHA, seed: int = 0) -> Comparison:
    """Test the claim "A is smaller than B" (e.g. A learns in fewer episodes)."""
    a = np.asarray([x for x in a if x is not None and np.isfinite(x)], dtype=float)
    b = np.asarray([x for x in b if x is not None and np.isfinite(x)], dtype=float)
    ma, _ = mean_std(a)
    mb, _ = mean_std(b)
    diff = mb - ma
    rel = diff / mb if mb not in (0.0,) and np.isfinite(mb) else math.nan
    t, p = welch(a, b)
    ci_d, ci_r = bootstrap_ci(a, b, seed=seed)
    agrees = bool(np.isfinite(diff) and diff > 0)
    direction = 'agrees' if agrees else ('none' if diff == 0 else 'opposite')
    v, note = verdict(agrees, p, ci_d, min(a.size, b.size), alpha)
    if direction == 'none' and v != 'cannot test':
        note = f'No difference (equal means, p = {p:.3g}).' + note.split(').', 1)[-1]
    return Comparison(int(a.size), int(b.size), ma, mb, diff, rel, t, p, ci_d, ci_r,
                      agrees, direction, v, note)


def verdict(direction_agrees: bool, p: float, ci_diff: tuple[float, float], n: int,
            alpha: float = ALPHA) -> tuple[str, str]:
    """The verdict rule of this module's docstring; returns (verdict, note)."""
    few = ''
    if n < PAPER_RUNS:
        few = f' Only {n} seed(s) per group (the paper used {PAPER_RUNS}): low power.'
    if n < 2 or not np.isfinite(p):
        return 'cannot test', f'Fewer than 2 seeds in a group: no significance test.{few}'
    ci_excludes = ci_diff[0] > 0 or ci_diff[1] < 0
    if direction_agrees and p < alpha and ci_excludes:
        return 'reproduces', f'Direction agrees, p = {p:.3g} < {alpha}, CI excludes 0.{few}'
    if not direction_agrees:
        sig = 'significantly ' if p < alpha and ci_excludes else ''
        return 'does not reproduce', f'Observed direction is {sig}opposite (p = {p:.3g}).{few}'
    return 'does not reproduce', (
        f'Direction agrees but not significant (p = {p:.3g}'
        f'{", CI includes 0" if not ci_excludes else ""}).{few}')

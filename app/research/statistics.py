"""Agreement between two measurement methods on paired values (pure functions).

Bland-Altman analysis (Bland & Altman, Lancet 1986; Stat Methods Med Res 1999) of the
differences ``method − reference``, the Pearson correlation and the paired t-test,
all with SciPy's statistics:

* ``bias``: the mean difference, with its 95 % confidence interval from
  :func:`scipy.stats.ttest_rel` (t distribution, ``n − 1`` degrees of freedom);
* ``sd``: the sample standard deviation of the differences (``ddof=1``);
* ``loa_lower``/``loa_upper``: ``bias ∓ 1.96 sd``, each with the approximate 95 %
  confidence interval of Bland & Altman (1999, §4.2):
  ``loa ± t(0.975, n − 1) · sd · sqrt(1/n + 1.96² / (2 (n − 1)))``;
* ``pearson_r`` with the Fisher-z 95 % interval (:func:`scipy.stats.pearsonr`);
* ``paired_t_p``: the two-sided p of the paired t-test (bias = 0).

Values that are undefined for the data (an SD of one pair, a correlation of constant
values) are ``None``, never NaN.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis.lazy_module import lazy_module
from app.research.differences import mae_and_sd

if TYPE_CHECKING:
    from scipy import stats
else:
    stats = lazy_module("scipy.stats")

#: The normal quantile of the 95 % limits of agreement.
LOA_Z = 1.96
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    low: float
    high: float


@dataclass(frozen=True)
class Agreement:
    """Agreement statistics of ``n`` pairs, in the unit of the compared quantity."""

    n: int
    mae: float | None
    bias: float | None
    bias_ci: Interval | None
    sd: float | None
    loa_lower: float | None
    loa_lower_ci: Interval | None
    loa_upper: float | None
    loa_upper_ci: Interval | None
    pearson_r: float | None
    pearson_r_ci: Interval | None
    paired_t_p: float | None


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _interval(low: float, high: float) -> Interval | None:
    if not (math.isfinite(low) and math.isfinite(high)):
        return None
    return Interval(float(low), float(high))


def _loa_ci(loa: float, sd: float, n: int) -> Interval:
    half = stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * sd * math.sqrt(
        1.0 / n + LOA_Z**2 / (2.0 * (n - 1)))
    return Interval(loa - half, loa + half)


def _pearson(method: np.ndarray, reference: np.ndarray) -> tuple[float | None, Interval | None]:
    if method.size < 2 or np.ptp(method) == 0 or np.ptp(reference) == 0:
        return None, None
    result = stats.pearsonr(method, reference)
    r = _finite(result.statistic)
    if method.size < 4 or r is None or abs(r) == 1.0:
        return r, None  # Fisher's z needs n > 3 and |r| < 1
    ci = result.confidence_interval(confidence_level=CONFIDENCE)
    return r, _interval(ci.low, ci.high)


def agreement(method: Sequence[float], reference: Sequence[float]) -> Agreement:
    """Agreement of paired values ``method[i]`` and ``reference[i]`` (module docstring).

    Parameters
    ----------
    method, reference : sequences of float, same length
        The two methods' values of one quantity (e.g. frequency in Hz, peak-to-peak
        amplitude in mm) on the same sessions.

    Returns
    -------
    Agreement
        ``n = 0``: every statistic ``None``; ``n = 1``: only ``mae`` and ``bias``.
    """
    m = np.asarray(method, dtype=float)
    r = np.asarray(reference, dtype=float)
    if m.shape != r.shape or m.ndim != 1:
        raise ValueError(f"paired values differ in shape: {m.shape} and {r.shape}")
    n = int(m.size)
    if n == 0:
        return Agreement(0, *([None] * 11))
    d = m - r
    bias = float(d.mean())
    _, mae, sd = mae_and_sd(m, r)  # the table's two numbers, defined once
    assert mae is not None
    if sd is None:
        return Agreement(1, mae, bias, *([None] * 9))
    loa_lower, loa_upper = bias - LOA_Z * sd, bias + LOA_Z * sd
    pearson_r, pearson_ci = _pearson(m, r)
    bias_ci: Interval | None = None
    p: float | None = None
    if sd > 0:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            test = stats.ttest_rel(m, r)
        p = _finite(test.pvalue)
        ci = test.confidence_interval(confidence_level=CONFIDENCE)
        bias_ci = _interval(ci.low, ci.high)
    return Agreement(
        n=n, mae=mae, bias=bias, bias_ci=bias_ci, sd=sd,
        loa_lower=loa_lower, loa_lower_ci=_loa_ci(loa_lower, sd, n),
        loa_upper=loa_upper, loa_upper_ci=_loa_ci(loa_upper, sd, n),
        pearson_r=pearson_r, pearson_r_ci=pearson_ci, paired_t_p=p,
    )


def wilson_interval(successes: int, n: int) -> Interval | None:
    """Wilson's score interval (95 %) of a proportion ``successes / n`` (None without
    trials): it stays within [0, 1] and covers near its nominal level for small n,
    where the normal approximation does not."""
    if n <= 0:
        return None
    z = float(stats.norm.ppf(0.5 + CONFIDENCE / 2))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return Interval(max(0.0, centre - half), min(1.0, centre + half))

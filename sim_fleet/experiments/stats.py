"""The statistics every experiment reports: mean ± sd with a 95 % t interval, polynomial fits with R²,
one-sided Welch tests, rank agreement (Kendall's τ and W) and correlations. Small samples are the rule
here (4 runs, 5 seeds), hence t intervals, not normal ones."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

CI_LEVEL = 0.95


def summarize(values: Sequence[float]) -> dict[str, Any]:
    """``n``, ``mean``, ``sd`` (ddof 1), ``ci95`` (t interval of the mean; NaN below 2 values) and the
    finite ``values`` themselves (NaNs dropped and counted in ``missing``)."""
    arr = np.asarray([float(v) for v in values], dtype=np.float64)
    finite = arr[np.isfinite(arr)]
    n = int(finite.size)
    mean = float(finite.mean()) if n else math.nan
    sd = float(finite.std(ddof=1)) if n >= 2 else math.nan
    if n >= 2:
        half = float(sps.t.ppf(0.5 + CI_LEVEL / 2, n - 1)) * sd / math.sqrt(n)
        ci = [mean - half, mean + half]
    else:
        ci = [math.nan, math.nan]
    return {"n": n, "mean": mean, "sd": sd, "ci95": ci, "values": finite.tolist(),
            "missing": int(arr.size - n)}


def polyfit(x: Sequence[float], y: Sequence[float], degree: int) -> dict[str, Any]:
    """Least-squares polynomial of ``degree`` (coefficients highest power first, as ``numpy.polyval``)
    and its R² over the finite points; ValueError when there are not more distinct x than ``degree``."""
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if np.unique(xa).size <= degree:
        raise ValueError(f"a degree-{degree} fit needs more than {degree} distinct x, got {np.unique(xa).size}")
    coef = np.polyfit(xa, ya, degree)
    resid = ya - np.polyval(coef, xa)
    ss_tot = float(np.sum((ya - ya.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else math.nan
    return {"degree": degree, "coefficients": coef.tolist(), "r2": r2, "n": int(xa.size)}


def fit_minimum(coefficients: Sequence[float], lo: float, hi: float, samples: int = 4001) -> float:
    """The x in [lo, hi] where the polynomial is lowest (dense sampling: exact enough for a claim)."""
    xs = np.linspace(lo, hi, samples)
    return float(xs[int(np.argmin(np.polyval(np.asarray(coefficients), xs)))])


def welch_greater(a: Sequence[float], b: Sequence[float]) -> float:
    """One-sided p-value of mean(a) > mean(b) (Welch's t test); NaN with fewer than 2 values a side."""
    aa = np.asarray(a, dtype=np.float64)
    bb = np.asarray(b, dtype=np.float64)
    aa, bb = aa[np.isfinite(aa)], bb[np.isfinite(bb)]
    if aa.size < 2 or bb.size < 2:
        return math.nan
    res = sps.ttest_ind(aa, bb, equal_var=False, alternative="greater")
    return float(res.pvalue)


def kendall_tau(a: Sequence[float], b: Sequence[float]) -> float:
    """Kendall's τ between two scorings of the same items (NaN for fewer than 2 items)."""
    if len(a) < 2 or np.ptp(np.asarray(a, dtype=np.float64)) == 0 or np.ptp(np.asarray(b, dtype=np.float64)) == 0:
        return math.nan  # a constant scoring ranks nothing
    return float(sps.kendalltau(a, b).statistic)


def kendall_w(ranks: np.ndarray) -> float:
    """Kendall's coefficient of concordance of ``ranks`` (m raters × n items, ranks 1..n, no ties):
    1 when every rater ranks alike, 0 for no agreement; NaN for one rater or one item."""
    r = np.asarray(ranks, dtype=np.float64)
    m, n = r.shape
    if m < 2 or n < 2:
        return math.nan
    totals = r.sum(axis=0)
    s = float(np.sum((totals - totals.mean()) ** 2))
    return 12.0 * s / (m * m * (n**3 - n))


def correlation(x: Sequence[float], y: Sequence[float]) -> dict[str, Any]:
    """Pearson's r and Spearman's ρ (with p-values) over the pairs where both are finite."""
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    n = int(xa.size)
    if n < 3 or np.ptp(xa) == 0 or np.ptp(ya) == 0:
        return {"n": n, "pearson_r": math.nan, "pearson_p": math.nan, "spearman_rho": math.nan,
                "spearman_p": math.nan}
    pr = sps.pearsonr(xa, ya)
    sr = sps.spearmanr(xa, ya)
    return {"n": n, "pearson_r": float(pr.statistic), "pearson_p": float(pr.pvalue),
            "spearman_rho": float(sr.statistic), "spearman_p": float(sr.pvalue)}


def ranks_ascending(values: Sequence[float]) -> list[int]:
    """Rank 1 for the lowest value (NaN last; ties broken by position)."""
    arr = np.asarray(values, dtype=np.float64)
    key = np.where(np.isfinite(arr), arr, np.inf)
    order = np.argsort(key, kind="stable")
    ranks = np.empty(len(arr), dtype=np.int64)
    ranks[order] = np.arange(1, len(arr) + 1)
    return ranks.tolist()


def nanmean(values: Sequence[float] | np.ndarray) -> float:
    """Mean of the finite values; NaN (and no warning) when there is none."""
    arr = np.asarray(values, dtype=np.float64).ravel()
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else math.nan

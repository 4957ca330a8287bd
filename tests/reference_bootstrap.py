"""A reference for ``metrics.bootstrap_ci``: scipy's BCa interval over every resample in one batch.

``reference_bootstrap_ci`` asks ``scipy.stats.bootstrap`` (9999 resamples, ``np.random.default_rng(0)``, BCa and
the percentile interval if BCa is not finite) with ``bootstrap_ci``'s conventions for a sample without spread;
it needs memory quadratic in the sample's size, which is why the package computes the interval in bounded memory
(tests/test_bootstrap.py holds the two equal bit for bit up to ``metrics.EXACT_MAX_N`` values).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import DegenerateDataWarning, bootstrap

from nmpc_gym.evaluation.metrics import STATISTICS


def reference_bootstrap_ci(values: np.ndarray, statistic: str = "mean") -> tuple[float, float, float]:
    """(estimate, low, high) of the 95 % interval of ``statistic`` over the finite ``values``, from scipy."""
    func = STATISTICS[statistic]
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return np.nan, np.nan, np.nan
    est = float(func(a, axis=-1))
    if a.size == 1 or np.ptp(a) <= 1e-12 * max(1.0, abs(est)):
        return est, est, est
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)
        for method in ("BCa", "percentile"):
            ci = bootstrap(
                (a,), func, confidence_level=0.95, method=method, rng=np.random.default_rng(0)
            ).confidence_interval
            if np.isfinite(ci.low) and np.isfinite(ci.high):
                return est, float(ci.low), float(ci.high)
    return est, float(a.min()), float(a.max())

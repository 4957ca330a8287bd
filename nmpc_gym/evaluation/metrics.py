"""Tracking, transient, effort and compute metrics as pure numpy functions.

Signals are arrays over time (axis 0), one column per output or input; per-output metrics return one
value per column. ``t`` is in seconds and ``dt`` is the sampling period.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nmpc_gym.references import STEPS

TRANSIENT_TIME = 0.5  # [s] errors before this are excluded from the "after the transient" metrics
SETTLING_BAND = 0.02  # 2 % settling band


def _2d(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a[:, None] if a.ndim == 1 else a


def rmse(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(_2d(e) ** 2, axis=0))


def iae(e: np.ndarray, dt: float) -> np.ndarray:
    """Integral of |e| (rectangle rule)."""
    return np.sum(np.abs(_2d(e)), axis=0) * dt


def ise(e: np.ndarray, dt: float) -> np.ndarray:
    return np.sum(_2d(e) ** 2, axis=0) * dt


def itae(e: np.ndarray, t: np.ndarray, dt: float) -> np.ndarray:
    return np.sum(np.asarray(t)[:, None] * np.abs(_2d(e)), axis=0) * dt


def normalized_rmse(e: np.ndarray, r: np.ndarray) -> np.ndarray:
    """RMSE(e) / std(r); NaN where the reference is constant (std < 1e-12)."""
    s = np.std(_2d(r), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 1e-12, rmse(e) / np.where(s > 1e-12, s, 1.0), np.nan)


def max_abs(e: np.ndarray) -> np.ndarray:
    return np.max(np.abs(_2d(e)), axis=0)


def step_response(y: np.ndarray, t: np.ndarray, y0: np.ndarray, yf: np.ndarray, t_step: float) -> dict[str, np.ndarray]:
    """Overshoot [%], 10-90 % rise time [s] and 2 % settling time [s] after a step at ``t_step``.

    Times are measured from ``t_step``; NaN when the response never rises / settles. Overshoot is
    relative to the step size |yf - y0| and 0 when the response stays on its side of yf.
    """
    y = _2d(y)
    t = np.asarray(t, float)
    after = t >= t_step
    ys, ts = y[after], t[after] - t_step
    size = np.asarray(yf, float) - np.asarray(y0, float)
    n = y.shape[1]
    over, rise, settle = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):
        if abs(size[i]) < 1e-12 or len(ys) == 0:
            continue
        frac = (ys[:, i] - y0[i]) / size[i]  # 0 before, 1 at the target
        over[i] = max(0.0, float(frac.max() - 1.0)) * 100.0
        t10 = np.nonzero(frac >= 0.1)[0]
        t90 = np.nonzero(frac >= 0.9)[0]
        if len(t10) and len(t90):
            rise[i] = ts[t90[0]] - ts[t10[0]]
        outside = np.nonzero(np.abs(frac - 1.0) > SETTLING_BAND)[0]
        if len(outside) == 0:
            settle[i] = 0.0
        elif outside[-1] < len(ts) - 1:
            settle[i] = ts[outside[-1] + 1]
    return {"overshoot_pct": over, "rise_time": rise, "settling_time": settle}


def control_effort(u: np.ndarray, dt: float) -> np.ndarray:
    """Integral of u^2 per input."""
    return np.sum(_2d(u) ** 2, axis=0) * dt


def total_variation(u: np.ndarray) -> np.ndarray:
    """Sum of |u(k) - u(k-1)| per input."""
    return np.sum(np.abs(np.diff(_2d(u), axis=0)), axis=0)


def saturation_fraction(u: np.ndarray, u_max: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Fraction of samples with |u| at or beyond its limit, per input."""
    return np.mean(np.abs(_2d(u)) >= np.asarray(u_max) * (1 - tol), axis=0)


def compute_stats(ct: np.ndarray, dt: float) -> dict[str, float]:
    """p50 / p95 / max compute time [ms] and the number of deadline misses (compute > dt)."""
    ct = np.asarray(ct, float)
    if ct.size == 0:
        return {"ct_p50_ms": np.nan, "ct_p95_ms": np.nan, "ct_max_ms": np.nan, "deadline_misses": 0}
    return {
        "ct_p50_ms": float(np.median(ct) * 1e3),
        "ct_p95_ms": float(np.percentile(ct, 95) * 1e3),
        "ct_max_ms": float(ct.max() * 1e3),
        "deadline_misses": int(np.sum(ct > dt)),
    }


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle half, ``scipy.stats.trim_mean(values, 0.25)`` (a quarter of
    the values, rounded down, cut from each end); non-finite values dropped, NaN for none."""
    from scipy.stats import trim_mean

    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    return float(trim_mean(a, 0.25)) if a.size else np.nan


def _iqm_axis(a: np.ndarray, axis: int = -1) -> np.ndarray:
    from scipy.stats import trim_mean

    return trim_mean(a, 0.25, axis=axis)


STATISTICS: dict[str, Callable[..., Any]] = {"mean": np.mean, "median": np.median, "iqm": _iqm_axis}


# An episode *lost the reference* when its error is at least the reference's own scale: nRMSE (RMSE / std(r))
# above LOST_LEVEL, where a constant output at the reference's mean scores 1 (a lagging sine reaches it at 60 degrees
# of phase); on steps, where std(r) is 0 after the transient, RMSE above LOST_LEVEL x the plant's step size
# (``lost_scale``). Measured: in the results page's runs PID, the loosest tracker, has group medians of nRMSE
# 0.40-0.78 (its worst episode, 1.01 on the arm's irregular reference, is lost), pidnmpc's trapped Van der Pol
# episodes 1.7-2.5; dmc on the pendulum, which spins, RMSE 8-10 rad on steps (16-20x the step size) and nRMSE
# 22-54 on sine and irregular (seeds 0-4).
LOST_LEVEL = 1.0
# The tail rule beside it (``in_tail``): an episode far above its own group's median, a mean set by a few episodes.
TAIL_FACTOR = 3.0  # above TAIL_FACTOR x the group's median ...
TAIL_FLOOR = 0.1  # ... and above this error (nRMSE; RMSE in output units on steps): at medians of 1e-4 to 1e-2,
# 3x the median is still close tracking


def lost_reference(values: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Which errors (one per episode) lost the reference: above ``LOST_LEVEL x scale``, judged against the
    reference's scale, not the group's, so a group whose every episode is lost counts every one. ``scale``: 1 for
    nRMSE, the step size for a step's RMSE (``lost_scale``). Non-finite errors count as lost."""
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"lost_reference: scale must be a finite number > 0 (1 for nRMSE, the step size for a "
                         f"step's RMSE), got {scale!r}")  # fmt: skip
    a = np.asarray(values, float)
    return ~np.isfinite(a) | (a > LOST_LEVEL * scale)


def lost_scale(reference: str, step_size: Sequence[float]) -> float:
    """The scale ``lost_reference`` judges a reference's first summary metric on: 1 for nRMSE, the plant's largest
    step size for a step reference (whose metric is the RMSE in output units)."""
    return float(max(step_size)) if reference in STEPS else 1.0


def in_tail(values: np.ndarray) -> np.ndarray:
    """Which of a group's errors (one per episode) are its tail: above ``TAIL_FACTOR`` x the group's median and
    above ``TAIL_FLOOR``. A group whose every episode is lost has no tail (``lost_reference`` counts those).
    Non-finite errors count as in the tail."""
    a = np.asarray(values, float)
    finite = a[np.isfinite(a)]
    if finite.size == 0:
        return ~np.isfinite(a)
    return ~np.isfinite(a) | (a > max(TAIL_FACTOR * float(np.median(finite)), TAIL_FLOOR))


def share_above(values: np.ndarray, factor: float = 3.0) -> float:
    """Share of the (finite) values above ``factor`` times their median: the tail a mean hides. NaN for no
    values."""
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return np.nan
    return float(np.mean(a > factor * np.median(a)))


RESAMPLES = 9999  # bootstrap resamples of every interval
EXACT_MAX_N = 5000  # up to this many values: scipy's BCa itself (the intervals of every page so far, bit for bit)
BATCH_VALUES = 1 << 20  # resampled values held at once (8 MB of float64): memory O(n), not O(resamples x n)


def bootstrap_ci(values: np.ndarray, confidence: float = 0.95, statistic: str = "mean") -> tuple[float, float, float]:
    """(estimate, low, high): a statistic and its bootstrap confidence interval (BCa, 9999 resamples).

    ``statistic`` is "mean" (default), "median" or "iqm" (``iqm``). Non-finite values are dropped; NaNs for
    no values; the interval collapses to the estimate for one value or identical values. Deterministic (the
    resampling generator is seeded), so a summary is reproducible. BCa falls back to the percentile interval
    where it is undefined (tiny or tied samples), and that to the range of the values.

    Memory is linear in the number of values n: the resamples are drawn ``BATCH_VALUES`` values at a time.
    Up to ``EXACT_MAX_N`` values the interval is ``scipy.stats.bootstrap``'s (bit for bit what it was before
    the batching); above, ``bca_interval`` draws the same resamples from the same seeded stream and replaces
    scipy's O(n^2) jackknife by an O(n log n) one (the same numbers to rounding). Time grows as
    ``RESAMPLES`` x n; the last ``MEMO_SIZE`` intervals are remembered, so asking again costs a digest.
    """
    return bootstrap_cis([(values, statistic)], confidence)[0]


def bootstrap_cis(samples: Sequence[tuple[Any, str]], confidence: float = 0.95) -> list[tuple[float, float, float]]:
    """``bootstrap_ci`` of each (values, statistic): the same numbers, computed together. Samples of more than
    ``EXACT_MAX_N`` finite values and the same size share each batch of resample indices (the same size and seed
    draw the same indices for every one of them), so the k columns of a summary's group cost one draw, not k."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    out: list[tuple[float, float, float] | None] = []
    pending: dict[int, list[tuple[int, np.ndarray, str, float, tuple]]] = {}
    for i, (values, statistic) in enumerate(samples):
        if statistic not in STATISTICS:
            raise ValueError(f"unknown statistic {statistic!r}; valid: {list(STATISTICS)}")
        a = np.asarray(values, float)
        a = a[np.isfinite(a)]
        if a.size == 0:
            out.append((np.nan, np.nan, np.nan))
            continue
        est = float(STATISTICS[statistic](a, axis=-1))
        if a.size == 1 or np.ptp(a) <= 1e-12 * max(1.0, abs(est)):
            out.append((est, est, est))
            continue
        key = (hashlib.blake2b(a.tobytes(), digest_size=16).digest(), a.size, confidence, statistic)
        if key in _MEMO:  # a summary asks again for the same values' interval (summary.md, then with figures)
            out.append(_MEMO[key])
        elif a.size <= EXACT_MAX_N:
            out.append(_remember(key, _interval(a, statistic, confidence, est)))
        else:
            out.append(None)
            pending.setdefault(a.size, []).append((i, a, statistic, est, key))
    for same_size in pending.values():
        dists = bootstrap_distributions([a for _, a, *_ in same_size], [s for _, _, s, *_ in same_size])
        for (i, a, statistic, est, key), theta_b in zip(same_size, dists, strict=True):
            out[i] = _remember(key, _interval(a, statistic, confidence, est, theta_b))
    return out  # type: ignore[return-value]  # every None was filled


def _remember(key: tuple, interval: tuple[float, float, float]) -> tuple[float, float, float]:
    _MEMO[key] = interval
    while len(_MEMO) > MEMO_SIZE:
        _MEMO.pop(next(iter(_MEMO)))
    return interval


MEMO_SIZE = 4096  # intervals remembered (by a digest of the values): a few hundred kB
_MEMO: dict[tuple[bytes, int, float, str], tuple[float, float, float]] = {}


def _interval(
    a: np.ndarray, statistic: str, confidence: float, est: float, theta_b: np.ndarray | None = None
) -> tuple[float, float, float]:
    with np.errstate(all="ignore"):
        for method in ("BCa", "percentile"):  # BCa can be undefined for tiny samples
            if a.size <= EXACT_MAX_N:
                lo, hi = _scipy_interval(a, statistic, confidence, method)
            else:
                lo, hi = bca_interval(a, statistic, confidence, method, theta_b)
            if np.isfinite(lo) and np.isfinite(hi):
                return est, lo, hi
    return est, float(a.min()), float(a.max())


def _scipy_interval(a: np.ndarray, statistic: str, confidence: float, method: str) -> tuple[float, float]:
    import warnings

    from scipy.stats import DegenerateDataWarning, bootstrap

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)  # ties (a median): the percentile interval next
        ci = bootstrap(
            (a,),
            STATISTICS[statistic],
            n_resamples=RESAMPLES,
            batch=max(1, BATCH_VALUES // a.size),
            confidence_level=confidence,
            method=method,
            rng=np.random.default_rng(0),
        ).confidence_interval
    return float(ci.low), float(ci.high)


def bootstrap_distribution(a: np.ndarray, statistic: str, resamples: int = RESAMPLES, seed: int = 0) -> np.ndarray:
    """The statistic of ``resamples`` bootstrap resamples of ``a``, drawn ``BATCH_VALUES`` values at a time from
    ``default_rng(seed)``: the resamples of ``scipy.stats.bootstrap`` with that generator (the same indices,
    drawn as int32), in O(n) memory."""
    return bootstrap_distributions([a], [statistic], resamples, seed)[0]


def bootstrap_distributions(
    arrays: Sequence[np.ndarray], statistics: Sequence[str], resamples: int = RESAMPLES, seed: int = 0
) -> list[np.ndarray]:
    """``bootstrap_distribution`` of several samples of one size from one draw of the resample indices (the
    same indices that each would draw alone, so the same numbers)."""
    n = arrays[0].size
    if any(a.size != n for a in arrays):
        raise ValueError(f"the samples must have one size, got {[a.size for a in arrays]}")
    if n >= 2**31:
        raise ValueError(f"at most 2**31 - 1 values, got {n}")
    funcs = [STATISTICS[s] for s in statistics]
    rng = np.random.default_rng(seed)
    batch = max(1, BATCH_VALUES // n)
    outs = [np.empty(resamples) for _ in arrays]
    for k in range(0, resamples, batch):
        m = min(batch, resamples - k)
        idx = rng.integers(0, n, (m, n), dtype=np.int32)
        for a, func, out in zip(arrays, funcs, outs, strict=True):
            out[k : k + m] = func(a[idx], axis=-1)
    return outs


def jackknife(a: np.ndarray, statistic: str) -> np.ndarray:
    """The statistic of ``a`` with each value left out in turn, in O(n) memory (the leave-one-out mean, or
    order statistics and prefix sums of the sorted values for the median and the IQM); in sorted order for
    the median and IQM, which the BCa acceleration does not depend on."""
    n = a.size
    if statistic == "mean":
        return (a.sum() - a) / (n - 1)
    s = np.sort(a)
    i = np.arange(n)  # the rank left out; r[k] = s[k] below it, s[k + 1] from it on

    def rest(k: int) -> np.ndarray:  # the k-th smallest of the n - 1 values left, for each i
        return np.where(k < i, s[k], s[min(k + 1, n - 1)])

    m = n - 1
    if statistic == "median":
        return rest(m // 2) if m % 2 else (rest(m // 2 - 1) + rest(m // 2)) / 2.0
    g = int(0.25 * m)  # trim_mean's cut from each end of the n - 1 values
    p = np.concatenate(([0.0], np.cumsum(s)))
    middle = np.where(i < g, p[m - g + 1] - p[g + 1], np.where(i >= m - g, p[m - g] - p[g], p[m - g + 1] - p[g] - s))
    return middle / (m - 2 * g)


def bca_interval(
    a: np.ndarray, statistic: str, confidence: float, method: str = "BCa", theta_b: np.ndarray | None = None
) -> tuple[float, float]:
    """The bootstrap interval of ``scipy.stats.bootstrap`` (two-sided, ``method`` "BCa" or "percentile",
    ``default_rng(0)``, ``RESAMPLES``) in O(n) memory: ``bootstrap_distribution`` and the O(n) ``jackknife``;
    NaNs where BCa is undefined. Efron & Tibshirani (1993) 14.3, as scipy."""
    from scipy.special import ndtr, ndtri
    from scipy.stats import quantile

    if theta_b is None:  # (``bootstrap_distribution(a, statistic)``, if the caller drew it already)
        theta_b = bootstrap_distribution(a, statistic)
    alpha = (1.0 - confidence) / 2.0
    if method == "percentile":
        levels = np.array([alpha, 1.0 - alpha])
    elif method == "BCa":
        theta = STATISTICS[statistic](a, axis=-1)
        z0 = ndtri((np.count_nonzero(theta_b < theta) + np.count_nonzero(theta_b <= theta)) / (2.0 * theta_b.size))
        theta_i = jackknife(a, statistic)
        u = (a.size - 1) * (theta_i.mean() - theta_i)
        a_hat = 1 / 6 * (np.sum(u**3) / a.size**3) / (np.sum(u**2) / a.size**2) ** 1.5
        z = np.array([ndtri(alpha), -ndtri(alpha)])
        levels = ndtr(z0 + (z0 + z) / (1.0 - a_hat * (z0 + z)))
    else:
        raise ValueError(f"unknown method {method!r}; valid: ['BCa', 'percentile']")
    if not np.all(np.isfinite(levels)):
        return np.nan, np.nan
    lo, hi = quantile(theta_b, levels)
    return float(lo), float(hi)


OFFSET_WINDOW = 1.0  # [s] the steady offset of a step is the mean error over the episode's last second


def steady_offset(
    y: np.ndarray, r: np.ndarray, t: np.ndarray, size: np.ndarray, window: float = OFFSET_WINDOW
) -> np.ndarray:
    """|mean(y - r)| over the last ``window`` seconds in % of the step size (NaN for a zero step)."""
    last = np.asarray(t) >= np.asarray(t)[-1] - window + 1e-12
    err = np.abs(np.mean((_2d(y) - _2d(r))[last], axis=0))
    size = np.abs(np.asarray(size, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(size > 1e-12, 100.0 * err / np.where(size > 1e-12, size, 1.0), np.nan)


PER_OUTPUT = (
    "rmse",
    "nrmse",
    "iae",
    "ise",
    "itae",
    "max_error",
    "overshoot_pct",
    "rise_time",
    "settling_time",
    "steady_offset_pct",
)
PER_INPUT = ("effort", "total_variation", "saturation")


def episode_metrics(ep: Any, step: bool, transient: float = TRANSIENT_TIME) -> dict[str, float]:
    """Every metric of an Episode as a flat dict (per-output/input values suffixed _0, _1, ...).

    Tracking metrics use the true outputs after ``transient`` seconds; step metrics (overshoot, rise,
    settling, steady offset over the last second) are computed when ``step`` is true, with the step read
    off the reference.
    """
    t, y, r = ep.times, _2d(ep.outputs), _2d(ep.references)
    keep = t >= transient - 1e-12
    e = (y - r)[keep]
    n = y.shape[1]
    nan = np.full(n, np.nan)
    if e.size:
        vals: dict[str, np.ndarray] = {
            "rmse": rmse(e),
            "nrmse": normalized_rmse(e, r[keep]),
            "iae": iae(e, ep.dt),
            "ise": ise(e, ep.dt),
            "itae": itae(e, t[keep], ep.dt),
            "max_error": max_abs(e),
        }
    else:  # the episode ended within the transient
        vals = {k: nan for k in ("rmse", "nrmse", "iae", "ise", "itae", "max_error")}
    sr = {"overshoot_pct": nan, "rise_time": nan, "settling_time": nan, "steady_offset_pct": nan}
    if step:
        jumps = np.nonzero(np.any(np.abs(np.diff(r, axis=0)) > 0, axis=1))[0]
        if len(jumps):
            k = jumps[0] + 1
            sr = step_response(y, t, r[0], r[-1], float(t[k]))
            sr["steady_offset_pct"] = steady_offset(y, r, t, r[-1] - r[0])
    vals.update(sr)
    u = _2d(ep.actions) if len(ep.actions) else np.zeros((0, len(ep.u_max)))
    u_applied = np.clip(u, -ep.u_max, ep.u_max)
    vals.update(
        {
            "effort": control_effort(u_applied, ep.dt),
            "total_variation": total_variation(u_applied),
            "saturation": saturation_fraction(u_applied, ep.u_max),
        }
    )
    out: dict[str, float] = {}
    for key, arr in vals.items():
        for i, v in enumerate(np.atleast_1d(arr)):
            out[f"{key}_{i}"] = float(v)
    with np.errstate(all="ignore"):
        out["nrmse_worst"] = float(np.nanmax(vals["nrmse"])) if np.any(np.isfinite(vals["nrmse"])) else np.nan
    out["rmse_worst"] = float(np.max(vals["rmse"])) if e.size else np.nan
    out["return"] = float(np.sum(ep.rewards))
    out["steps"] = int(len(ep.rewards))
    out["fallbacks"] = int(np.sum(ep.fallbacks))
    out["diverged"] = bool(ep.terminated)
    out.update(compute_stats(ep.compute_times, ep.dt))
    return out

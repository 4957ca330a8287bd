"""bootstrap_ci in bounded memory: scipy's one-batch numbers (tests/reference_bootstrap.py) bit for bit up to
EXACT_MAX_N values, scipy's interval to rounding above, and the textbook normal interval for a large sample."""

import numpy as np
import pytest
from scipy.stats import bootstrap

from nmpc_gym.evaluation import metrics as M
from nmpc_gym.evaluation.metrics import STATISTICS, bca_interval, bootstrap_ci, jackknife
from reference_bootstrap import reference_bootstrap_ci


def samples() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [
        np.array([0.1, 0.2, 0.4, 0.35, 0.15]),  # five seeds
        np.array([0.3, 0.3, 0.3, 0.31]),  # ties: BCa undefined for the median, the percentile interval
        np.array([1.0, 2.0]),
        rng.lognormal(size=10),
        np.concatenate([rng.normal(0.02, 0.002, 57), [0.9, 1.7, np.nan]]),  # a tail and a NaN
        rng.lognormal(size=150),
        rng.exponential(size=999),
        rng.integers(0, 4, 301).astype(float),  # heavy ties
        rng.lognormal(size=M.EXACT_MAX_N),  # the largest sample of the exact path: batches of 209 resamples
    ]


@pytest.mark.parametrize("statistic", list(STATISTICS))
def test_the_reference_intervals_bit_for_bit_up_to_the_switch(statistic):
    for a in samples():
        assert bootstrap_ci(a, statistic=statistic) == reference_bootstrap_ci(a, statistic), (statistic, a.size)


@pytest.mark.parametrize("statistic", list(STATISTICS))
def test_the_jackknife_is_the_leave_one_out_statistic(statistic):
    rng = np.random.default_rng(3)
    for n in (2, 3, 4, 5, 8, 9, 12, 33, 100):
        a = np.round(rng.lognormal(size=n), 1)  # ties too
        direct = np.array([STATISTICS[statistic](np.delete(a, i), axis=-1) for i in range(n)])
        if statistic != "mean":
            direct = np.array([STATISTICS[statistic](np.delete(np.sort(a), i), axis=-1) for i in range(n)])
        np.testing.assert_allclose(jackknife(a, statistic), direct, rtol=1e-12, atol=0)


@pytest.mark.parametrize("statistic", list(STATISTICS))
@pytest.mark.parametrize("method", ["BCa", "percentile"])
def test_the_bounded_interval_is_scipys(statistic, method):
    """Above the switch the interval is computed apart from scipy; at sizes where scipy still fits it gives
    scipy's numbers to rounding (the same resamples, another jackknife)."""
    rng = np.random.default_rng(11)
    for a in (rng.lognormal(size=40), rng.exponential(size=701), rng.normal(1.0, 0.3, 2500)):
        ci = bootstrap(
            (a,), STATISTICS[statistic], method=method, rng=np.random.default_rng(0), batch=200
        ).confidence_interval
        np.testing.assert_allclose(bca_interval(a, statistic, 0.95, method), (ci.low, ci.high), rtol=1e-9)


def test_a_large_sample_has_the_normal_interval_of_the_mean():
    a = np.random.default_rng(5).lognormal(0.0, 0.5, 20_000)
    assert a.size > M.EXACT_MAX_N
    M._MEMO.clear()
    (mean, lo, hi), (med, mlo, mhi), (q, qlo, qhi) = M.bootstrap_cis([(a, "mean"), (a, "median"), (a, "iqm")])
    half = 1.96 * a.std(ddof=1) / np.sqrt(a.size)  # the textbook interval, an independent reference
    assert mean == a.mean() and lo < mean < hi
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.03)
    assert (lo + hi) / 2 == pytest.approx(mean, abs=0.05 * half)
    # the median's asymptotic interval: 1.96 / (2 f(m) sqrt(n)), f the lognormal density at its median
    f = 1.0 / (np.exp(0.0) * 0.5 * np.sqrt(2 * np.pi))
    assert (mhi - mlo) / 2 == pytest.approx(1.96 / (2 * f * np.sqrt(a.size)), rel=0.1)
    assert qlo < q < qhi and q == pytest.approx(M.iqm(a))


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match=r"confidence must be in \(0, 1\), got 95"):
        bootstrap_ci(np.ones(3), confidence=95)
    with pytest.raises(ValueError, match=r"unknown method 'basic'; valid: \['BCa', 'percentile'\]"):
        bca_interval(np.arange(5.0), "mean", 0.95, "basic")


def test_an_interval_asked_again_is_remembered_not_recomputed(monkeypatch):
    a = np.random.default_rng(2).lognormal(size=50)
    first = bootstrap_ci(a, statistic="median")
    calls = []
    monkeypatch.setattr(M, "_scipy_interval", lambda *args: calls.append(args) or (0.0, 0.0))
    assert bootstrap_ci(a.copy(), statistic="median") == first and not calls  # the same values: remembered
    assert bootstrap_ci(a[1:], statistic="median") == (float(np.median(a[1:])), 0.0, 0.0) and len(calls) == 1
    assert bootstrap_ci(a, statistic="mean") != first and len(calls) == 2  # another statistic: computed


def test_intervals_computed_together_share_the_draws_and_equal_each_alone(monkeypatch):
    """bootstrap_cis: the samples above EXACT_MAX_N of one size draw their resample indices once, and every
    interval equals bootstrap_ci of its sample alone (the same indices), for each statistic."""
    rng = np.random.default_rng(3)
    n = M.EXACT_MAX_N + 1
    samples = [(rng.standard_normal(n), "mean"), (rng.exponential(size=n), "median"), (rng.random(n), "iqm")]
    samples += [(rng.standard_normal(n + 7), "mean"), (rng.standard_normal(50), "mean")]  # another size; exact
    alone = []
    for values, statistic in samples:
        M._MEMO.clear()
        alone.append(bootstrap_ci(values, statistic=statistic))
    M._MEMO.clear()
    calls = []
    draw = M.bootstrap_distributions
    monkeypatch.setattr(M, "bootstrap_distributions", lambda a, s, *x: calls.append(len(a)) or draw(a, s, *x))
    assert M.bootstrap_cis(samples) == alone
    assert sorted(calls) == [1, 3]  # one draw for the three samples of size n, one for size n + 7

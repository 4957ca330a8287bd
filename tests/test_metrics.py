import numpy as np
import pytest

from nmpc_gym.evaluation import metrics as M

DT = 0.01
T = np.arange(0, 2.0 + DT / 2, DT)


def test_error_integrals_on_a_constant_error():
    e = np.full(100, 0.5)
    assert M.rmse(e)[0] == pytest.approx(0.5)
    assert M.iae(e, DT)[0] == pytest.approx(0.5)  # 0.5 for 1 s
    assert M.ise(e, DT)[0] == pytest.approx(0.25)
    t = np.arange(100) * DT
    assert M.itae(e, t, DT)[0] == pytest.approx(0.5 * np.sum(t) * DT)
    assert M.max_abs(-e)[0] == 0.5


def test_normalized_rmse_of_a_sine_and_constant_reference():
    r = np.sin(2 * np.pi * T)
    assert M.normalized_rmse(0.1 * r, r)[0] == pytest.approx(0.1)
    assert np.isnan(M.normalized_rmse(np.ones(5), np.ones(5))[0])


def test_step_response_of_a_first_order_lag():
    tau, t_step = 0.1, 0.2
    y = np.where(T >= t_step, 1.0 - np.exp(-(T - t_step) / tau), 0.0)
    sr = M.step_response(y, T, np.array([0.0]), np.array([1.0]), t_step)
    assert sr["overshoot_pct"][0] == 0.0
    assert sr["rise_time"][0] == pytest.approx(tau * np.log(9), abs=DT)  # 10 % -> 90 %
    assert sr["settling_time"][0] == pytest.approx(-tau * np.log(0.02), abs=DT)


def test_step_response_overshoot_of_a_damped_oscillation_and_downward_step():
    zeta, wn = 0.3, 10.0
    wd = wn * np.sqrt(1 - zeta**2)
    s = 1 - np.exp(-zeta * wn * T) * (np.cos(wd * T) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * T))
    sr = M.step_response(2.0 - 2.0 * s, T, np.array([2.0]), np.array([0.0]), 0.0)
    expected = 100 * np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))
    assert sr["overshoot_pct"][0] == pytest.approx(expected, rel=0.02)
    never = M.step_response(np.zeros(len(T)), T, np.array([0.0]), np.array([1.0]), 0.0)
    assert np.isnan(never["rise_time"][0]) and np.isnan(never["settling_time"][0])


def test_effort_variation_saturation_and_compute_stats():
    u = np.array([[0.0, 1.0], [2.0, -1.0], [-2.0, 1.0]])
    np.testing.assert_allclose(M.control_effort(u, 0.5), [4.0, 1.5])
    np.testing.assert_allclose(M.total_variation(u), [6.0, 4.0])
    np.testing.assert_allclose(M.saturation_fraction(u, np.array([2.0, 5.0])), [2 / 3, 0.0])
    st = M.compute_stats(np.array([0.001, 0.002, 0.003, 0.02]), 0.01)
    assert st["ct_p50_ms"] == pytest.approx(2.5) and st["ct_max_ms"] == pytest.approx(20.0)
    assert st["deadline_misses"] == 1


def test_bootstrap_ci_agrees_with_the_normal_interval_for_a_large_sample():
    from nmpc_gym.evaluation.metrics import bootstrap_ci

    a = np.random.default_rng(5).normal(2.0, 0.5, 400)
    mean, lo, hi = bootstrap_ci(a)
    half = 1.96 * a.std(ddof=1) / np.sqrt(a.size)  # the textbook interval, an independent reference
    assert mean == pytest.approx(a.mean()) and lo < mean < hi
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)
    assert bootstrap_ci(a) == (mean, lo, hi)  # reproducible
    assert bootstrap_ci(np.array([0.3])) == (0.3, 0.3, 0.3)
    assert bootstrap_ci(np.array([0.3, 0.3, np.nan])) == (0.3, 0.3, 0.3)
    assert all(np.isnan(bootstrap_ci(np.array([np.nan]))))
    m, lo5, hi5 = bootstrap_ci(np.array([0.1, 0.2, 0.4, 0.35, 0.15]))  # five seeds: a finite, honest interval
    assert 0.1 <= lo5 < m < hi5 <= 0.4


def test_steady_offset_of_a_response_that_stops_short():
    t = np.arange(0, 3.0, DT)
    r = np.where(t >= 0.2, 0.5, 0.0)
    y = np.where(t >= 0.2, 0.5 - 0.1 * np.exp(-5 * (t - 0.2)) - 0.02, 0.0)  # settles 0.02 short (4 % of the step)
    off = M.steady_offset(y, r, t, np.array([0.5]))[0]
    tail = t >= t[-1] - 1.0 + 1e-12
    assert off == pytest.approx(100 * np.mean(0.1 * np.exp(-5 * (t[tail] - 0.2)) + 0.02) / 0.5)
    assert 4.0 < off < 4.01
    assert np.isnan(M.steady_offset(y, r, t, np.array([0.0]))[0])


def test_the_tail_is_three_times_the_median_and_above_the_floor():
    from nmpc_gym.evaluation.metrics import in_tail

    tracking = [0.006] * 9
    assert not in_tail(tracking + [0.072]).any()  # 12x the median, but tracking (below 0.1)
    assert in_tail(tracking + [0.5]).tolist() == [False] * 9 + [True]
    assert not in_tail([0.3] * 9 + [0.8]).any()  # 2.7x a median of 0.3: uniformly poor, no tail
    assert in_tail([0.3] * 9 + [0.95]).sum() == 1
    assert in_tail([0.01, float("nan")]).tolist() == [False, True]  # a non-finite error is in the tail
    assert in_tail([]).size == 0


def test_lost_is_judged_against_the_reference_s_scale_not_the_group_s():
    from nmpc_gym.evaluation.metrics import LOST_LEVEL, in_tail, lost_reference, lost_scale

    spinning = [22.1, 23.6, 41.7, 26.3, 27.1]  # dmc's pendulum on sines, nRMSE of seeds 0-4: every episode lost
    assert lost_reference(spinning).all() and not in_tail(spinning).any()  # the tail rule alone saw none
    assert not lost_reference([0.4, 0.78, 0.9, 0.99]).any()  # PID's loose tracking: below the reference's scale
    assert lost_reference([0.99, 1.01]).tolist() == [False, True] and LOST_LEVEL == 1.0
    assert lost_reference([0.01, float("nan"), float("inf")]).tolist() == [False, True, True]
    assert lost_reference([]).size == 0
    # on steps the metric is the RMSE in output units, judged against the plant's largest step size
    assert lost_scale("step", (0.8, 0.5)) == 0.8 and lost_scale("step_fixed", (0.5,)) == 0.5
    assert lost_scale("sine", (0.8, 0.5)) == 1.0
    assert lost_reference([0.7, 0.9], scale=0.8).tolist() == [False, True]
    for bad in (0.0, -1.0, float("nan"), float("inf"), "1"):
        with pytest.raises(ValueError, match="scale must be a finite number > 0"):
            lost_reference([0.1], scale=bad)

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

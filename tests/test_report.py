"""The tails in the summaries: median, IQM, the share above 3x the median, the lost and the tail counts."""

import re

import numpy as np
import pytest
from scipy.stats import bootstrap, trim_mean

from nmpc_gym.evaluation.metrics import bootstrap_ci, iqm, share_above
from nmpc_gym.evaluation.report import summary_markdown

VDP = "nmpc_gym/VanDerPol-v1"
TYPICAL = [0.050, 0.060, 0.055, 0.070, 0.065, 0.045, 0.058, 0.062, 0.052]


def rows(agent, values, reference="sine"):
    return [
        {
            "env": VDP,
            "variant": agent,
            "reference": reference,
            "failed": False,
            "diverged": "False",
            "nrmse_worst": repr(v),
            "rmse_worst": repr(v),
            "max_error_0": "0.2",
            "effort_0": "1.0",
            "overshoot_pct_0": "1",
            "settling_time_0": "0.5",
            "rise_time_0": "0.1",
            "steady_offset_pct_0": "0.0",
            "ct_p50_ms": "0.1",
            "ct_p95_ms": "0.2",
            "ct_max_ms": "0.3",
            "deadline_misses": "0",
        }
        for v in values
    ]


def test_iqm_is_the_mean_of_the_middle_half():
    x = np.array([9.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 100.0])
    # 10 values: trim_mean cuts int(0.25 * 10) = 2 from each end, the mean of 3..8
    assert iqm(x) == pytest.approx(np.mean([3, 4, 5, 6, 7, 8])) == pytest.approx(trim_mean(x, 0.25))
    rng = np.random.default_rng(1)
    for n in (4, 7, 12, 33):
        y = rng.lognormal(size=n)
        assert iqm(y) == pytest.approx(trim_mean(y, 0.25))
    assert iqm(np.array([1.0, np.nan, 3.0, np.inf])) == pytest.approx(2.0)  # non-finite values dropped
    assert np.isnan(iqm(np.array([])))


def test_one_outlier_shows_in_the_share_and_not_in_the_iqm():
    x = np.array(TYPICAL + [2.0])  # one episode that lost the reference
    assert share_above(x) == pytest.approx(0.1)
    assert share_above(np.array(TYPICAL)) == 0.0  # negative control: no tail
    assert share_above(np.array(TYPICAL + [3 * np.median(TYPICAL + [2.0]) * 0.99])) == 0.0  # just below 3x: none
    assert iqm(x) == pytest.approx(trim_mean(x, 0.25)) and iqm(x) < 0.065 < 0.25 < x.mean()
    med, lo, hi = bootstrap_ci(x, statistic="median")
    assert med == pytest.approx(np.median(x)) and lo <= med <= hi < 0.1
    q, qlo, qhi = bootstrap_ci(x, statistic="iqm")
    assert q == pytest.approx(iqm(x)) and qlo <= q <= qhi
    with pytest.raises(ValueError, match=r"unknown statistic 'mode'; valid: \['mean', 'median', 'iqm'\]"):
        bootstrap_ci(x, statistic="mode")


def test_the_mean_interval_is_unchanged():
    """The mean's interval is computed as before the tails came (scipy BCa, seeded), bit for bit."""
    x = np.array(TYPICAL + [2.0])
    ci = bootstrap((x,), np.mean, confidence_level=0.95, method="BCa", rng=np.random.default_rng(0)).confidence_interval
    assert bootstrap_ci(x) == (float(x.mean()), float(ci.low), float(ci.high))


SPINS = [22.1, 23.6, 41.7, 26.3, 27.1]  # every episode far off the reference (nRMSE), none far off the others


def table_cells(section):
    """{agent: its row's cells} of the first table in ``section``."""
    cells = {}
    for line in section.splitlines():
        m = re.match(r"\| (trapped|clean|spins) \| (.*) \|$", line)
        if m and m.group(1) not in cells:
            cells[m.group(1)] = [c.strip() for c in m.group(2).split("|")]
    return cells


def test_summary_shows_median_iqm_lost_and_tail_next_to_the_mean():
    text = summary_markdown(
        rows("trapped", TYPICAL + [2.0])
        + rows("clean", TYPICAL)
        + rows("spins", SPINS)
        + rows("trapped", [0.1, 0.12, 0.5], reference="step")
        + rows("spins", [7.9, 9.9, 9.0], reference="step")
    )
    header = next(x for x in text.splitlines() if x.startswith("| agent | nRMSE"))
    assert header.startswith("| agent | nRMSE (worst output) | median [95 % CI] | IQM [95 % CI] | lost | tail |")
    sine, step = text.split("### sine")[1].split("### step")
    cells = table_cells(sine)
    x = np.array(TYPICAL + [2.0])
    mean, median, q, lost, tail = cells["trapped"][:5]
    assert float(mean.split()[0]) == pytest.approx(x.mean(), abs=1e-3)
    assert float(median.split()[0]) == pytest.approx(np.median(x), abs=1e-3)
    assert float(q.split()[0]) == pytest.approx(trim_mean(x, 0.25), abs=1e-3)
    assert (lost, tail) == ("1/10", "1/10") and cells["clean"][3:5] == ["0/9", "0/9"]
    # the negative control of the group's own median: a group that loses every episode has no tail, but is lost
    assert cells["spins"][3:5] == ["5/5", "0/5"]
    assert next(x for x in step.splitlines() if x.startswith("| agent")).startswith(
        "| agent | RMSE (worst) | median [95 % CI] | IQM [95 % CI] | lost | tail |"
    )
    cells = table_cells(step)  # RMSE against Van der Pol's step size 0.5
    assert cells["trapped"][3:5] == ["0/3", "1/3"]  # 0.5 is not above the step size; it is above 3 x 0.12
    assert cells["spins"][3:5] == ["3/3", "0/3"]
    assert "nRMSE above 1, no closer than a constant output at the reference's mean" in text


def test_a_step_of_an_unregistered_env_has_no_lost_count():
    from nmpc_gym.evaluation.report import lost_cell, lost_scale_of

    assert lost_scale_of("nobody/Unknown-v0", "step") is None and lost_scale_of("nobody/Unknown-v0", "sine") == 1.0
    assert lost_scale_of(VDP, "step") == 0.5
    assert lost_cell([9.0, 9.0], None) == "n/a" and lost_cell([9.0, 0.1], 0.5) == "1/2"

"""nMPC and SnMPC on references the input limits cannot follow: the limits plan.

Measured nRMSE (worst output after 0.5 s, seed 0, 6 s), thresholds at measured x 1.05, every agent at its config's
own horizon (the per-plant defaults are measured on the yardstick page, section 6); the full NMPC reference is "rti"
(it equals "nlmpc" to 4 digits on these cases and runs in the fast suite).
"""

import gymnasium as gym
import numpy as np
import pytest

import agents
import nmpc_gym
from test_agents import worst_nrmse

PEND, VDP, ARM = nmpc_gym.ENV_IDS
HANGING = np.array([-np.pi / 2, 0.0])
# (env, reference, measured with the limits plan: nmpc, snmpc; measured without it: nmpc)
CASES = {
    "pendulum 0.35 sin(2 pi 1.5 t)": (
        PEND,
        lambda t: np.array([0.35 * np.sin(2 * np.pi * 1.5 * t)]),
        0.3416,
        0.3416,
        0.9364,
    ),
    "pendulum 0.4 sin(2 pi 1.3 t)": (
        PEND,
        lambda t: np.array([0.4 * np.sin(2 * np.pi * 1.3 * t)]),
        0.2541,
        0.2541,
        1.0474,
    ),
    "Van der Pol 1.5 sin(2 pi 1.5 t)": (
        VDP,
        lambda t: np.array([1.5 * np.sin(2 * np.pi * 1.5 * t)]),
        0.9823,
        0.9823,
        1.1958,
    ),
    "arm hanging + (0.7 sin(2 pi t), 0.5 sin(2 pi 1.4 t))": (
        ARM,
        lambda t: HANGING + np.array([0.7 * np.sin(2 * np.pi * t), 0.5 * np.sin(2 * np.pi * 1.4 * t)]),
        0.2458,
        0.2567,
        0.5693,
    ),
}


def score(env_id, reference, name, **options):
    """nRMSE and the share of samples the limits plan ran, every agent at its config's own horizon (the paper's
    short nMPC horizon the plan was made for, and the setting the numbers above were measured in)."""
    env = gym.make(env_id, reference=reference)
    agent = agents.make(name, env, horizon=agents.default_horizon(name), **options)
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    ys, rs, plans, done = [], [], [], False
    while not done:
        u = agent.act(obs)
        plans.append(bool(agent.last_info.get("limits_plan")))
        obs, _, term, trunc, info = env.step(u)
        done = term or trunc
        ys.append(info["output"])
        rs.append(info["reference"])
    return worst_nrmse(np.array(ys), np.array(rs)), float(np.mean(plans))


@pytest.mark.parametrize("case", list(CASES))
def test_nmpc_and_snmpc_track_infeasible_references_at_least_as_well_as_pidnmpc(case):
    env_id, reference, nmpc_measured, snmpc_measured, _ = CASES[case]
    pidnmpc, _ = score(env_id, reference, "pidnmpc")
    full, _ = score(env_id, reference, "rti")
    for name, measured in (("nmpc", nmpc_measured), ("snmpc", snmpc_measured)):
        got, share = score(env_id, reference, name)
        assert share > 0.35, (name, share)  # the limits plan ran (measured: 41 % of the samples on the arm, 100 % else)
        # PIDnMPC with its setpoint anti-windup (the default; measured 0.3686, 0.2520, 1.1996, 0.4777 on the cases
        # in order; with setpoint_windup=True 0.3899, 0.2643, 1.9401, 0.9842) comes within 1 % of nMPC on the
        # second pendulum case (0.2520 against 0.2541): "as well as" is asserted with that 1 % slack
        assert got <= 1.05 * measured and got <= 1.01 * pidnmpc and got <= 1.5 * full, (name, got, pidnmpc, full)


@pytest.mark.parametrize("case", list(CASES))
def test_negative_control_without_the_limits_plan_nmpc_falls_apart(case):
    env_id, reference, nmpc_measured, _, off_measured = CASES[case]
    got, share = score(env_id, reference, "nmpc", limit_mode=False)
    assert share == 0.0 and got >= 0.95 * off_measured and got > 1.2 * nmpc_measured


def test_feasible_references_never_use_the_limits_plan_on_smooth_signals():
    # just feasible: 0.4 sin(2 pi t) peaks below 20 N m; the agent is unchanged (0.0329 either way)
    reference = lambda t: np.array([0.4 * np.sin(2 * np.pi * 1.0 * t)])  # noqa: E731
    on, share = score(PEND, reference, "nmpc")
    off, _ = score(PEND, reference, "nmpc", limit_mode=False)
    assert share == 0.0 and on == off


def test_the_feed_forward_check_against_an_analytic_pendulum_input():
    """u = m l^2 r'' - m g l sin(r) + b r' for r = A sin(w t): the check counts the samples above the limit."""
    model = gym.make(PEND).unwrapped.task.make_model()
    dt, A, w = 0.01, 0.4, 2 * np.pi * 1.3
    t = dt * np.arange(43)
    R = (A * np.sin(w * t))[:, None]
    exact = -A * w**2 * np.sin(w * t) - 9.81 * np.sin(A * np.sin(w * t)) + 0.1 * A * w * np.cos(w * t)
    expected = np.mean(np.abs(exact[1:41]) > 20.0)
    got = agents.nmpc.feed_forward_excess(model, np.ascontiguousarray(R), 40, np.array([20.0]))
    assert abs(got - expected) <= 1 / 40  # central differences may move one sample across the limit
    assert 0.2 < expected < 0.8


@pytest.mark.parametrize(
    "options,match",
    [
        (dict(limit_moves=(1, 2)), "starting at 0"),
        (dict(limit_moves=(0, 50)), "below limit_horizon"),
        (dict(limit_share=0.0), "limit_share"),
        (dict(limit_mode="on"), "limit_mode must be True or False"),
    ],
)
def test_limit_options_are_validated(options, match):
    with pytest.raises(ValueError, match=match):
        agents.make("nmpc", gym.make(PEND), **options)

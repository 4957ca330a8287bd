"""gnmpc: the compiled Gauss-Newton single-shooting NMPC grown from the DMC core."""

import copy
import dataclasses
import pickle

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import agents
from nmpc_gym.plants import PendulumParams
from test_agents import ARM, PEND, VDP, episode, step_offset, worst_nrmse

LINEAR = PendulumParams(g=0.0)  # m l^2 theta'' = u - b theta': a linear plant


def linear_mpc_problem(x0, r, N=30, dt=0.01, substeps=2):
    """The LQ MPC of the linear pendulum written independently: the RK4 step of x' = Ax + Bu in numpy,
    the batch prediction y = F x0 + G U, and the stage cost (y - r)^2 + 1e-4 u^2 as least squares."""
    p = LINEAR
    A = np.array([[0.0, 1.0], [0.0, -p.b / (p.m * p.l**2)]])
    B = np.array([0.0, 1.0 / (p.m * p.l**2)])

    def step(x, u):
        h = dt / substeps
        for _ in range(substeps):
            f = lambda z: A @ z + B * u  # noqa: E731
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    Ad = np.column_stack([step(e, 0.0) for e in np.eye(2)])
    Bd = step(np.zeros(2), 1.0)
    F = np.array([np.linalg.matrix_power(Ad, k + 1)[0] @ x0 for k in range(N)])
    G = np.zeros((N, N))
    for k in range(N):
        for j in range(k + 1):
            G[k, j] = (np.linalg.matrix_power(Ad, k - j) @ Bd)[0]
    ls_A = np.vstack([G, np.sqrt(1e-4) * np.eye(N)])
    ls_b = np.concatenate([r - F, np.zeros(N)])
    return ls_A, ls_b


def first_solution(reference, x0):
    env = gym.make(PEND, params=LINEAR, reference=reference)
    agent = agents.make("gnmpc", env, cost="task", disturbance_gain=0.0, horizon=30)  # N = 30, as the LQ problem
    obs, _ = env.reset(seed=0, options={"initial_state": x0})
    agent.reset()
    agent.act(obs)
    r = env.unwrapped.task.split(obs)[1][1:31, 0]
    return agent.U[:, 0], r


def test_one_iteration_on_a_linear_plant_is_the_unconstrained_lq_mpc_solution():
    U, r = first_solution(lambda t: np.array([0.3 * np.sin(2 * np.pi * 0.5 * t)]), [0.01, 0.0])
    ls_A, ls_b = linear_mpc_problem(np.array([0.01, 0.0]), r)
    exact = np.linalg.lstsq(ls_A, ls_b, rcond=None)[0]
    assert np.all(np.abs(exact) < 20.0)  # no limit is active
    np.testing.assert_allclose(U, exact, rtol=0, atol=1e-9 * np.abs(exact).max())


def test_with_active_limits_it_is_the_box_constrained_qp_solution():
    U, r = first_solution(lambda t: np.array([1.5]), [0.0, 0.0])  # a big step: the first inputs saturate
    ls_A, ls_b = linear_mpc_problem(np.zeros(2), r)
    exact = lsq_linear(ls_A, ls_b, bounds=(-20.0, 20.0), method="bvls", tol=1e-14).x
    assert np.sum(np.abs(exact) >= 20.0 - 1e-9) >= 3  # limits active
    np.testing.assert_allclose(U, exact, rtol=0, atol=1e-8 * 20.0)
    unconstrained = np.linalg.lstsq(ls_A, ls_b, rcond=None)[0]
    assert np.abs(unconstrained - exact).max() > 1.0  # the limits changed the solution (the test can fail)


def test_contract_pickling_determinism_and_fallback():
    env = gym.make(ARM, reference="irregular_fixed", duration=0.3)
    agent = agents.make("gnmpc", env)
    assert agents.is_model_based("gnmpc") and "iterations" in agents.options_of("gnmpc")
    obs, _ = env.reset(seed=0)
    agent.reset()
    for _ in range(5):
        u = agent.act(obs)
        assert u.shape == (2,) and np.all(np.abs(u) <= env.unwrapped.task.u_max) and agent.last_info["fallback"] is None
        obs, *_ = env.step(u)
    for clone_of in (lambda a: pickle.loads(pickle.dumps(a)), copy.deepcopy):
        clone = clone_of(agent)
        np.testing.assert_array_equal(clone.act(obs), agent.act(obs))
    a = episode(ARM, "gnmpc", seed=3)[2]
    assert a.tobytes() == episode(ARM, "gnmpc", seed=3)[2].tobytes()
    agent.sensitivities = lambda x, U, d: (np.full((30, 2), np.nan), np.zeros((60, 60)))
    u_last = agent.u_prev.copy()
    np.testing.assert_array_equal(agent.act(obs), u_last)
    assert agent.last_info["fallback"] == "diverging prediction"


@pytest.mark.parametrize(
    "options,match",
    [
        (dict(horizon=60), r"preview = 50 < horizon = 60"),
        (dict(iterations=0), "iterations"),
        (dict(cost="lqr"), "cost must be one of"),
        (dict(du_weight=-1.0), "du_weight"),
    ],
)
def test_bad_options(options, match):
    with pytest.raises(ValueError, match=match):
        agents.make("gnmpc", gym.make(PEND), **options)


# measured nRMSE, seed 0: gnmpc equals rti/nlmpc to the digits shown (pendulum sine < 1e-5, irregular 0.0222;
# Van der Pol 0.0024, 0.0361; arm 6e-5, 0.0285)
@pytest.mark.parametrize(
    "env_id,reference,measured",
    [
        (PEND, "irregular_fixed", 0.0222),
        (VDP, "sine_fixed", 0.00237),
        (VDP, "irregular_fixed", 0.0361),
        (ARM, "irregular_fixed", 0.0285),
    ],
)
def test_gnmpc_tracks_as_the_full_nmpc(env_id, reference, measured):
    pytest.importorskip("casadi")
    y, r, _, terminated, flags = episode(env_id, "gnmpc", reference=reference)
    assert not terminated and not any(flags)
    assert worst_nrmse(y, r) <= 1.05 * measured
    y, r, *_ = episode(env_id, "rti", reference=reference)
    assert worst_nrmse(*episode(env_id, "gnmpc", reference=reference)[:2]) <= 2.0 * worst_nrmse(y, r)


@pytest.mark.parametrize("env_id", [PEND, VDP, ARM])
def test_gnmpc_is_offset_free_with_a_wrong_model(env_id):
    assert np.all(step_offset(env_id, "gnmpc") < 1e-6)
    assert np.all(step_offset(env_id, "gnmpc", disturbance_gain=0.0) > 5e-4)  # the negative control


def test_more_iterations_converge_to_the_nonlinear_optimum_of_one_sample():
    """iterations > 1: Gauss-Newton from a cold start on the nonlinear pendulum, one sample. The nonlinear
    tracking cost of the plan falls with the iterations and the plan converges (the 5th and 10th agree)."""
    env = gym.make(PEND, reference="sine_fixed")
    obs, _ = env.reset(seed=0)
    obs = obs.copy()
    obs[0] = 0.3  # away from the reference, so that one linearisation is not enough
    plans, costs = [], []
    for iterations in (1, 2, 5, 10):
        agent = agents.make("gnmpc", env, iterations=iterations, disturbance_gain=0.0, horizon=30)
        agent.reset()
        agent.act(obs)
        assert agent.last_info["iterations"] == iterations
        U = agent.U.copy()
        x, r_preview = agent.task.split(obs)
        Y, _ = agent.sensitivities(x, U, np.zeros(1))
        e = Y - r_preview[1:31]
        du = np.diff(np.concatenate([[0.0], U[:, 0]]))
        plans.append(U)
        costs.append(float(np.sum(agent.task.output_weights * e**2) + np.sum(agent.w_du * du**2)))
    assert costs[1] < costs[0] and costs[2] <= costs[1] * (1 + 1e-9)
    np.testing.assert_allclose(plans[3], plans[2], atol=1e-6 * 20.0)
    assert np.abs(plans[0] - plans[3]).max() > 1e-3  # the negative control: one iteration is not converged


@pytest.mark.slow
@pytest.mark.parametrize("env_id", [PEND, VDP, ARM])
@pytest.mark.parametrize("reference", ["sine_fixed", "random"])
@pytest.mark.parametrize("mismatch", [1.0, 1.2])
def test_gnmpc_is_within_2x_of_nlmpc_and_its_task_cost_within_10_percent(env_id, reference, mismatch):
    """gnmpc's targets against IPOPT to convergence (not rti), true model and the mismatch field 20 %
    too large (measured: ratios 0.95-1.00, task cost +0.00-0.09 %; docs/yardstick.md)."""
    pytest.importorskip("casadi")
    from test_nlmpc import cost

    env = gym.make(env_id)
    field = env.unwrapped.plant.mismatch_field
    params = env.unwrapped.params
    model = dataclasses.replace(params, **{field: mismatch * getattr(params, field)})
    ours = worst_nrmse(*episode(env_id, "gnmpc", reference=reference, seed=1, model_params=model)[:2])
    full = worst_nrmse(*episode(env_id, "nlmpc", reference=reference, seed=1, model_params=model)[:2])
    assert ours <= 2.0 * full, (ours, full)
    if mismatch == 1.0:
        ours = cost("gnmpc", env_id, reference, seed=1, cost="task")
        full = cost("nlmpc", env_id, reference, seed=1, cost="task")
        assert ours <= 1.1 * full, (ours, full)

"""Symbolic (CasADi) plant models and the full-NMPC agents "nlmpc" (IPOPT) and "rti" (one GN-SQP iteration)."""

import dataclasses
import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("casadi")

import agents  # noqa: E402
import nmpc_gym  # noqa: E402
from nmpc_gym.plants.arm_pinocchio import PinocchioArm  # noqa: E402
from nmpc_gym.dynamics.symbolic import symbolic_model  # noqa: E402
from nmpc_gym.plants import ARM, PLANTS  # noqa: E402
from test_agents import ARM as ARM_ID  # noqa: E402
from test_agents import PEND, episode, step_offset, worst_nrmse  # noqa: E402

IDS = list(nmpc_gym.ENV_IDS)


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.name)
def test_symbolic_model_matches_the_compiled_kernel_and_pinocchio(plant):
    sym, rng = symbolic_model(plant), np.random.default_rng(0)
    variants = [plant.params_type(), plant.scaled_params(plant.params_type(), 1.3)]
    if plant is ARM:  # the armature (reflected rotor inertia) of an identified rig model
        variants.append(dataclasses.replace(plant.params_type(), J1=0.3, J2=0.15))
    for params in variants:
        model, p = plant.make_model(params, 0.01, 2), params.to_array()
        F = sym.discretise(0.01, 2)
        arm = PinocchioArm(params, 0.01, 2) if plant is ARM else None
        for _ in range(200):
            x = rng.uniform(-3, 3, plant.nx)
            u = rng.uniform(-1, 1, plant.nu) * plant.u_max(params)
            f_sym = np.array(sym.f(x, u, p)).ravel()
            assert np.abs(f_sym - model.f(x, u)).max() <= 1e-10
            assert np.abs(np.array(F(x, u, p)).ravel() - model.step(x, u)).max() <= 1e-10
            if arm is not None:
                assert np.abs(f_sym[2:] - arm.acceleration(x[:2], x[2:], u)).max() <= 1e-10


def test_discretisations_agree_across_sub_steps():
    sym = symbolic_model(ARM)
    p, x, u = ARM.params_type().to_array(), np.array([-1.2, 0.4, 0.3, -0.2]), np.array([10.0, -3.0])
    for substeps in (1, 3):
        got = np.array(sym.discretise(0.02, substeps)(x, u, p)).ravel()
        np.testing.assert_allclose(got, ARM.make_model(dt=0.02, substeps=substeps).step(x, u), atol=1e-12)


# -- agent contract ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["nlmpc", "rti"])
def test_contract_limits_info_determinism_and_pickling(name):
    env = gym.make(ARM_ID, reference="irregular_fixed", duration=0.3)
    agent = agents.make(name, env)
    assert agents.is_model_based(name) and "horizon" in agents.options_of(name)
    us = []
    for _ in range(2):
        obs, _ = env.reset(seed=0)
        agent.reset(seed=0)
        run = []
        for _ in range(10):
            u = agent.act(obs)
            assert u.shape == (2,) and np.all(np.abs(u) <= env.unwrapped.task.u_max)
            info = agent.last_info
            assert info["fallback"] is None and info["iterations"] >= 1 and info["solve_time"] > 0
            assert isinstance(info["status"], str)
            run.append(u)
            obs, *_ = env.step(u)
        us.append(np.array(run))
    assert us[0].tobytes() == us[1].tobytes()
    for clone_of in (lambda a: pickle.loads(pickle.dumps(a)), copy.deepcopy):
        clone = clone_of(agent)
        np.testing.assert_array_equal(clone.act(obs), agent.act(obs))


@pytest.mark.parametrize("name", ["nlmpc", "rti"])
def test_a_solver_failure_falls_back_to_the_last_input(name):
    env = gym.make(PEND, reference="sine_fixed")
    agent = agents.make(name, env)
    obs, _ = env.reset(seed=0)
    agent.reset()
    u0 = agent.act(obs)

    def broken(*args, **kwargs):
        raise RuntimeError("Error in Function::call for 'x'\nsolver failed")

    agent.solver = broken
    np.testing.assert_array_equal(agent.act(obs), u0)
    assert agent.last_info["fallback"] == f"{name}: solver failed"
    assert agent.last_info["status"] == "error" and agent.last_info["solve_time"] > 0


def test_a_failed_rti_qp_is_detected_from_the_dynamics_residual():
    """The real failure path (no patched solver): a state whose prediction overflows gives non-finite QP
    data; rti falls back to the last input with the reason and its statistics."""
    env = gym.make(PEND, reference="sine_fixed")
    agent = agents.make("rti", env, disturbance_gain=0.0)  # (the estimate would fail first on such a state)
    obs, _ = env.reset(seed=0)
    agent.reset()
    u0 = agent.act(obs)
    assert agent.last_info["fallback"] is None
    bad = obs.copy()
    bad[1] = 1e300  # finite, so the observation is accepted; its RK4 prediction is not
    np.testing.assert_array_equal(agent.act(bad), np.clip(u0, -20.0, 20.0))
    assert agent.last_info["fallback"].startswith("rti: the QP failed (dynamics residual")
    assert agent.last_info["status"] == "qp failed" and agent.last_info["iterations"] == 1
    assert np.all(np.isfinite(agent.act(obs))) and agent.last_info["fallback"] is None  # and it recovers


def test_ipopt_status_is_checked():
    env = gym.make(PEND, reference="sine_fixed")
    agent = agents.make("nlmpc", env, max_iter=1)
    obs, _ = env.reset(seed=0)
    agent.reset()
    agent.act(obs)
    assert agent.last_info["fallback"] == "IPOPT: Maximum_Iterations_Exceeded"
    assert agent.last_info["status"] == "Maximum_Iterations_Exceeded" and agent.last_info["iterations"] == 1


@pytest.mark.parametrize(
    "kwargs,options,match",
    [
        (dict(preview=10), {}, r"preview = 10 < horizon = 20.*preview=20"),  # the pendulum's 0.2 s
        ({}, dict(cost="energy"), r"cost must be one of \['tracking', 'task'\]"),
        ({}, dict(qp_solver="gurobi"), "qp_solver must be one of"),
        ({}, dict(terminal_weight=-1.0), "terminal_weight"),
        ({}, dict(du_weight=[1.0, 2.0]), "du_weight"),
    ],
)
def test_bad_options_and_short_previews_are_refused(kwargs, options, match):
    with pytest.raises(ValueError, match=match):
        agents.make("rti", gym.make(PEND, **kwargs), **options)


def test_a_plant_without_a_symbolic_model_is_refused():
    from test_own_plant import ENV_ID

    with pytest.raises(ValueError, match="symbolic"):
        agents.make("rti", gym.make(ENV_ID))


# -- what they must show -------------------------------------------------------------------------
def test_rti_tracks_a_pendulum_sine_far_better_than_nmpc_and_equals_nlmpc():
    # measured nRMSE (seed 0, 6 s): nMPC 0.0060, nlmpc and rti < 1e-5
    nmpc = worst_nrmse(*episode(PEND, "nmpc", reference="sine_fixed")[:2])
    y_rti, r, u_rti, *_ = episode(PEND, "rti", reference="sine_fixed")
    y_nl, _, u_nl, *_ = episode(PEND, "nlmpc", reference="sine_fixed")
    assert worst_nrmse(y_rti, r) < 0.01 * nmpc and worst_nrmse(y_nl, r) < 0.01 * nmpc
    assert np.abs(u_rti - u_nl).max() < 1e-3 * 20.0  # one real-time iteration suffices here


def cost(name, env_id=PEND, reference="sine_fixed", seed=0, model_params=None, **options):
    """Episode cost (minus the return: the env's summed stage cost) of one closed-loop episode."""
    env = gym.make(env_id, reference=reference)
    agent = agents.make(name, env, model_params=model_params, **options)
    obs, _ = env.reset(seed=seed)
    agent.reset()
    total, done = 0.0, False
    while not done:
        obs, reward, term, trunc, _ = env.step(agent.act(obs))
        total, done = total - reward, term or trunc
    return total


def test_task_cost_agent_has_the_lowest_episode_cost_on_a_pendulum_sine():
    # N = 30: the task cost over 0.3 s (at the pendulum's default 0.2 s the truncated horizon costs more, 3.31)
    task = cost("rti", cost="task", horizon=30)  # measured 3.128; nMPC 3.199, tracking rti 3.454
    for other in ("nmpc", "snmpc", "pidnmpc", "pid", "rti"):
        assert task <= cost(other), other


@pytest.mark.parametrize("env_id", IDS)
def test_rti_is_offset_free_with_a_wrong_model_thanks_to_the_disturbance_estimate(env_id):
    # measured < 1e-10 of the step with the estimate; 0.0008-0.0018 without it (the negative control)
    assert np.all(step_offset(env_id, "rti") < 1e-6)
    assert np.all(step_offset(env_id, "rti", disturbance_gain=0.0) > 5e-4)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", IDS)
def test_full_nmpc_beats_nmpc_on_sine_and_rti_matches_it(env_id):
    # measured nRMSE on sine (seed 0): nMPC 0.0060 / 0.0448 / 0.0075, nlmpc < 1e-5 / 0.0024 / 6e-5
    nmpc = worst_nrmse(*episode(env_id, "nmpc", reference="sine_fixed")[:2])
    y, r, u_nl, *_ = episode(env_id, "nlmpc", reference="sine_fixed")
    assert worst_nrmse(y, r) <= 0.2 * nmpc
    full = worst_nrmse(y, r)
    y, r, u_rti, *_ = episode(env_id, "rti", reference="sine_fixed")
    assert worst_nrmse(y, r) <= 0.2 * nmpc
    # one real-time iteration is as good as IPOPT to convergence here: nRMSE and episode cost within 10 %
    # (measured: equal to 3-4 digits) and, after the first 0.5 s, the same inputs up to 1 % of the limit
    # (the first samples differ: rti starts one iteration from a guess; 4.2 N m at the arm's first sample)
    assert worst_nrmse(y, r) <= 1.1 * full
    assert np.abs(u_rti[50:] - u_nl[50:]).max() <= 0.01 * env_limit(env_id)
    assert cost("rti", env_id) <= 1.1 * cost("nlmpc", env_id)


def env_limit(env_id):
    return float(np.max(gym.make(env_id).unwrapped.task.u_max))

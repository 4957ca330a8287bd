import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import agents
import nmpc_gym
from nmpc_gym.plants import PendulumParams, VanDerPolParams
from nmpc_gym.evaluation import Agent

IDS = list(nmpc_gym.ENV_IDS)
MISMATCH = {"nmpc_gym/InvertedPendulum-v0": "m", "nmpc_gym/VanDerPol-v0": "mu", "nmpc_gym/TwoLinkArm-v0": "m2"}
STEP = {"nmpc_gym/InvertedPendulum-v0": [0.5], "nmpc_gym/VanDerPol-v0": [0.5], "nmpc_gym/TwoLinkArm-v0": [0.8, 0.6]}


def episode(env_id, name, reference="irregular", seed=0, model_params=None, **options):
    env = gym.make(env_id, reference=reference)
    agent = agents.make(name, env, model_params=model_params, **options)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    ys, rs, us, flags = [], [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        u = agent.act(obs)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= env.unwrapped.task.u_max)
        flags.append(agent.last_info["fallback"])
        obs, _, terminated, truncated, info = env.step(u)
        ys.append(info["output"])
        rs.append(info["reference"])
        us.append(u)
    return np.array(ys), np.array(rs), np.array(us), terminated, flags


def worst_nrmse(y, r, dt=0.01):
    k = int(round(0.5 / dt))
    e = y[k:] - r[k:]
    return float(np.max(np.sqrt(np.mean(e**2, axis=0)) / r[k:].std(axis=0)))


# -- construction and options -------------------------------------------------------------------
def test_unknown_names_and_options_list_the_valid_ones():
    env = gym.make(IDS[0])
    with pytest.raises(ValueError, match="valid names.*nmpc.*pidnmpc.*snmpc.*pid.*dmc.*zero"):
        agents.make("mpc", env)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['horizn'\].*valid options: \['horizon'"):
        agents.make("nmpc", env, horizn=10)
    with pytest.raises(ValueError, match="it takes none"):
        agents.make("zero", env, horizon=3)


@pytest.mark.parametrize("name,options,match", [
    ("nmpc", dict(horizon=0), "horizon"), ("nmpc", dict(control_horizon=30), "must not exceed"),
    ("nmpc", dict(lam=-1.0), "lam must be"), ("nmpc", dict(lam_rel=float("nan")), "lam_rel"),
    ("nmpc", dict(delta=0.0), "delta"),
    ("nmpc", dict(disturbance_gain=2.0), "disturbance_gain"), ("snmpc", dict(sensitivity="exact"), "fd"),
    ("snmpc", dict(alpha=0.0), "alpha"), ("snmpc", dict(alpha=[1.0, 2.0]), "alpha"),
    ("pid", dict(kp=[1.0, 2.0]), "kp"), ("pidnmpc", dict(step=-0.1), "step"),
    ("dmc", dict(model_horizon=10), "model_horizon"),
])
def test_bad_option_values(name, options, match):
    with pytest.raises(ValueError, match=match):
        agents.make(name, gym.make(IDS[0]), **options)


def test_model_params_must_match_the_plant():
    with pytest.raises(ValueError, match="PendulumParams"):
        agents.make("nmpc", gym.make(IDS[0]), model_params=VanDerPolParams())


@pytest.mark.parametrize("name", [n for n in agents.AGENT_NAMES if n not in ("td3", "ppo")])  # shipped models: sac
def test_protocol_predict_and_bad_observations(name):
    env = gym.make(IDS[2])
    agent = agents.make(name, env)
    assert isinstance(agent, Agent)
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    u, state = agent.predict(obs[None], None, np.array([True]), deterministic=True)
    assert u.shape == (1, 2) and state is None
    assert "compute_time" in agent.last_info and agent.last_info["fallback"] is None
    with pytest.raises(ValueError, match=rf"shape \({obs.size},\)"):
        agent.act(obs[:-1])
    bad = obs.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        agent.act(bad)
    with pytest.raises(ValueError, match="one env"):
        agent.predict(np.stack([obs, obs]))


def test_sb3_evaluate_policy_accepts_an_agent():
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(gym.make(IDS[1], reference="sine", duration=1.0))
    mean, _ = evaluate_policy(agents.make("snmpc", env), env, n_eval_episodes=2)
    assert np.isfinite(mean) and mean > -50


def test_same_observations_same_actions():
    a = episode(IDS[2], "nmpc", seed=3)[2]
    b = episode(IDS[2], "nmpc", seed=3)[2]
    assert a.tobytes() == b.tobytes()


# -- numerical trouble ----------------------------------------------------------------------------
def test_diverging_prediction_falls_back_to_the_last_input(monkeypatch):
    env = gym.make(IDS[0])
    agent = agents.make("nmpc", env)
    obs, _ = env.reset(seed=0)
    agent.reset()
    u0 = agent.act(obs)
    monkeypatch.setattr(agent.model, "rollout_outputs", lambda x0, U, n: np.full((len(U), n, 1), np.nan))
    u1 = agent.act(obs)
    assert agent.last_info["fallback"] == "diverging prediction"
    np.testing.assert_array_equal(u1, u0)


def test_ill_conditioned_matrix_falls_back(monkeypatch):
    env = gym.make(IDS[2])
    agent = agents.make("snmpc", env)  # no move suppression: a zero dynamic matrix is singular
    obs, _ = env.reset(seed=0)
    agent.reset()
    monkeypatch.setattr(agent.model, "rollout_outputs", lambda x0, U, n: np.zeros((len(U), n, 2)))
    u = agent.act(obs)
    assert agent.last_info["fallback"] == "ill-conditioned dynamic matrix"
    assert np.all(np.isfinite(u))


# -- analytic checks ------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id,params", [(IDS[0], PendulumParams(g=0.0)), (IDS[1], VanDerPolParams(mu=0.0))])
def test_nmpc_equals_linear_dmc_on_a_linear_plant(env_id, params):
    env = gym.make(env_id, params=params, reference="irregular")
    nmpc = agents.make("nmpc", env, delta=1.0)
    dmc = agents.make("dmc", env, delta=1.0, model_horizon=700)  # longer than the episode: exact
    obs, _ = env.reset(seed=0, options={"initial_state": [0.0, 0.0]})
    nmpc.reset()
    dmc.reset()
    diff, saturated = 0.0, 0
    for _ in range(600):
        u = nmpc.act(obs)
        diff = max(diff, float(np.abs(u - dmc.act(obs)).max()))
        saturated += bool(np.any(np.abs(u) >= env.unwrapped.task.u_max))
        obs, *_ = env.step(u)
    assert diff <= 1e-9
    assert saturated > 0  # the input limits (the constrained move) were exercised too


def test_analytic_sensitivity_close_to_finite_differences():
    y_fd, r, *_ = episode(IDS[2], "snmpc")
    y_an, *_ = episode(IDS[2], "snmpc", sensitivity="analytic")
    assert abs(worst_nrmse(y_fd, r) - worst_nrmse(y_an, r)) < 0.02


def test_pidnmpc_closed_loop_model_settles():
    for env_id in IDS:
        agent = agents.make("pidnmpc", gym.make(env_id))
        assert agent.settling_error < 0.01


# -- closed-loop quality (reconstruction section 7.3; numbers in the README) ----------------------
@pytest.mark.parametrize("env_id", IDS)
def test_tracking_quality_on_irregular_with_a_perfect_model(env_id):
    score = {}
    for name in ("pid", "pidnmpc", "nmpc", "snmpc"):
        y, r, _, terminated, flags = episode(env_id, name)
        assert not terminated and not any(flags), name
        score[name] = worst_nrmse(y, r)
    assert score["nmpc"] <= 0.5 * score["pid"], score
    assert score["snmpc"] <= 0.5 * score["pid"], score
    assert score["pidnmpc"] < score["pid"], score


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("name", ["nmpc", "snmpc", "pidnmpc"])
def test_offset_free_on_a_step_with_20_percent_model_mismatch(env_id, name):
    p = gym.make(env_id).unwrapped.params
    field = MISMATCH[env_id]
    wrong = dataclasses.replace(p, **{field: 1.2 * getattr(p, field)})
    y, r, _, terminated, flags = episode(env_id, name, reference="step", model_params=wrong)
    assert not terminated and not any(flags)
    offset = np.abs(np.mean(y[-100:] - r[-100:], axis=0))
    assert np.all(offset < 0.02 * np.array(STEP[env_id])), offset
    y_irr, r_irr, _, terminated, _ = episode(env_id, name, model_params=wrong)
    assert not terminated and worst_nrmse(y_irr, r_irr) < 0.5


def test_phi_trend_option():
    # perfect model: phi is only the linearisation error of y_hat(t+1|t), so the ramp changes little
    y, r, *_ = episode(IDS[0], "nmpc")
    y_t, r_t, u_t, _, _ = episode(IDS[0], "nmpc", phi_trend=True)
    assert worst_nrmse(y_t, r_t) == pytest.approx(worst_nrmse(y, r), rel=0.05)
    assert not np.array_equal(u_t, episode(IDS[0], "nmpc")[2])  # but the option is in effect
    wrong = dataclasses.replace(PendulumParams(), m=1.2)
    y, r, _, terminated, _ = episode(IDS[0], "snmpc", model_params=wrong, phi_trend=True)
    assert not terminated and worst_nrmse(y, r) < 0.2


def test_adaptive_pidnmpc_tracks_where_the_fixed_model_fails():
    # Van der Pol "random" (jumps of up to 2): the fixed closed-loop model breaks down, re-simulation does not
    fixed, adaptive = [], []
    for seed in (0, 1):
        y, r, _, term, flags = episode(IDS[1], "pidnmpc", reference="random", seed=seed)
        fixed.append(worst_nrmse(y, r))
        y, r, _, term, flags = episode(IDS[1], "pidnmpc", reference="random", seed=seed, adaptive=True)
        assert not term and not any(flags)
        adaptive.append(worst_nrmse(y, r))
    assert max(adaptive) < 1.0 and np.mean(adaptive) < 0.5 * np.mean(fixed), (fixed, adaptive)
    y, r, *_ = episode(IDS[2], "pidnmpc", adaptive=True)
    assert worst_nrmse(y, r) < 0.15  # and it tracks the arm on irregular (fixed model: 0.147)

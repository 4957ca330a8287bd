import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import agents
import agents.dmc_core
import agents.nmpc
import nmpc_gym
from agents.pid import PIDGains
from agents.rl.policy import UNTUNED
from nmpc_gym.plants import PendulumParams, VanDerPolParams
from nmpc_gym.evaluation import Agent

IDS = list(nmpc_gym.ENV_IDS)
PEND, VDP, ARM = IDS


def episode(env_id, name, reference="irregular_fixed", seed=0, model_params=None, **options):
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
    env = gym.make(PEND)
    with pytest.raises(ValueError, match="valid names.*nmpc.*pidnmpc.*snmpc.*pid.*dmc.*zero"):
        agents.make("mpc", env)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['horizn'\].*valid options: \['horizon'"):
        agents.make("nmpc", env, horizn=10)
    with pytest.raises(ValueError, match="it takes none"):
        agents.make("zero", env, horizon=3)


@pytest.mark.parametrize(
    "name,options,match",
    [
        ("nmpc", dict(horizon=0), "horizon"),
        ("nmpc", dict(control_horizon=30), "must not exceed"),
        ("nmpc", dict(lam=-1.0), "lam must be"),
        ("nmpc", dict(lam_rel=float("nan")), "lam_rel"),
        ("nmpc", dict(delta=0.0), "delta"),
        ("nmpc", dict(disturbance_gain=2.0), "disturbance_gain"),
        ("snmpc", dict(sensitivity="exact"), "fd"),
        ("snmpc", dict(alpha=0.0), "alpha"),
        ("snmpc", dict(alpha=[1.0, 2.0]), "alpha"),
        ("pid", dict(kp=[1.0, 2.0]), "kp"),
        ("pidnmpc", dict(delta=-0.1), "delta"),
        ("dmc", dict(model_horizon=10), "model_horizon"),
    ],
)
def test_bad_option_values(name, options, match):
    with pytest.raises(ValueError, match=match):
        agents.make(name, gym.make(PEND), **options)


def test_model_params_must_match_the_plant():
    with pytest.raises(ValueError, match="PendulumParams"):
        agents.make("nmpc", gym.make(PEND), model_params=VanDerPolParams())


@pytest.mark.parametrize("name", [n for n in agents.AGENT_NAMES if n not in UNTUNED])  # td3 ships no model
def test_protocol_predict_and_bad_observations(name):
    env = gym.make(ARM)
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

    def mean_return(name):
        env = Monitor(gym.make(VDP, reference="sine_fixed", duration=1.0))
        env.reset(seed=0)  # evaluate_policy resets without a seed: this seeds its episodes (1 and 2 of seed 0)
        mean, _ = evaluate_policy(agents.make(name, env), env, n_eval_episodes=2)
        return mean

    mean, zero = mean_return("snmpc"), mean_return("zero")
    # measured: SnMPC -5.70, the zero-action baseline -16.52 (ratio 0.345); thresholds: > -6.8 and < 0.5 x zero's
    assert np.isfinite(mean) and mean > -6.8 and mean > 0.5 * zero, (mean, zero)


def test_same_observations_same_actions():
    a = episode(ARM, "nmpc", seed=3)[2]
    b = episode(ARM, "nmpc", seed=3)[2]
    assert a.tobytes() == b.tobytes()


# -- numerical trouble ----------------------------------------------------------------------------
def test_diverging_prediction_falls_back_to_the_last_input(monkeypatch):
    env = gym.make(PEND)
    agent = agents.make("nmpc", env)
    obs, _ = env.reset(seed=0)
    agent.reset()
    u0 = agent.act(obs)
    monkeypatch.setattr(agent.model, "rollout_outputs", lambda x0, U, n: np.full((len(U), n, 1), np.nan))
    u1 = agent.act(obs)
    assert agent.last_info["fallback"] == "diverging prediction"
    np.testing.assert_array_equal(u1, u0)


def test_ill_conditioned_matrix_falls_back(monkeypatch):
    env = gym.make(ARM)
    agent = agents.make("snmpc", env)  # no move suppression: a zero dynamic matrix is singular
    obs, _ = env.reset(seed=0)
    agent.reset()
    monkeypatch.setattr(agent.model, "rollout_outputs", lambda x0, U, n: np.zeros((len(U), n, 2)))
    u = agent.act(obs)
    assert agent.last_info["fallback"] == "ill-conditioned dynamic matrix"
    assert np.all(np.isfinite(u))


# -- analytic checks ------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id,params", [(PEND, PendulumParams(g=0.0)), (VDP, VanDerPolParams(mu=0.0))])
def test_nmpc_equals_linear_dmc_on_a_linear_plant(env_id, params):
    env = gym.make(env_id, params=params, reference="irregular_fixed")
    # the identity is for the paper's nMPC, at the same horizon as the linear DMC
    nmpc = agents.make("nmpc", env, delta=1.0, limit_mode=False, horizon=20)
    dmc = agents.make("dmc", env, delta=1.0, model_horizon=700, horizon=20)  # longer than the episode: exact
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
    y_fd, r, *_ = episode(ARM, "snmpc")
    y_an, *_ = episode(ARM, "snmpc", sensitivity="analytic")
    # measured 0.0662 (finite differences) and 0.0658 (analytic): the same tracking, as in the prototype
    assert abs(worst_nrmse(y_fd, r) - worst_nrmse(y_an, r)) < 0.002
    assert not np.array_equal(y_fd, y_an)  # and the option is in effect


def test_pidnmpc_closed_loop_model_settles():
    for env_id in IDS:
        agent = agents.make("pidnmpc", gym.make(env_id))
        assert agent.settling_error < 0.01


# -- closed-loop quality (numbers in the README) --------------------------------------------------
# Worst-output nRMSE on "irregular_fixed", seed 0, perfect model, measured at the per-plant default horizons;
# thresholds are measured x 1.1. On Van der Pol the horizons that lose no seeded episode (nMPC, SnMPC 0.5 s) cost
# here: 0.0474 and 0.0648 at the former 0.2 s (docs/horizons.md states the cost on the families).
IRREGULAR = {
    PEND: {"pid": 0.759, "pidnmpc": 0.0589, "nmpc": 0.0329, "snmpc": 0.0299},
    VDP: {"pid": 0.716, "pidnmpc": 0.112, "nmpc": 0.198, "snmpc": 0.317},  # limits plan on jumps
    ARM: {"pid": 0.994, "pidnmpc": 0.0762, "nmpc": 0.0372, "snmpc": 0.0338},
}
BETTER_THAN_PID = {PEND: 0.2, VDP: 0.5, ARM: 0.2}  # the MPCs' error at most this share of PID's


@pytest.mark.parametrize("env_id", IDS)
def test_tracking_quality_on_irregular_with_a_perfect_model(env_id):
    score = {}
    for name in IRREGULAR[env_id]:
        y, r, _, terminated, flags = episode(env_id, name)
        assert not terminated and not any(flags), name
        score[name] = worst_nrmse(y, r)
    for name, measured in IRREGULAR[env_id].items():
        assert score[name] <= 1.1 * measured, (name, score)
    assert score["pid"] >= 0.9 * IRREGULAR[env_id]["pid"], score  # the baseline did not get easier
    assert max(score["nmpc"], score["snmpc"], score["pidnmpc"]) < BETTER_THAN_PID[env_id] * score["pid"], score


# The reconstruction's prototype (controllers-reconstruction.md, table 7.3), an independent implementation:
# RMSE per output over the whole 6 s, +20 % model mismatch (pendulum m, Van der Pol mu, arm m2).
PROTOTYPE = {
    (PEND, "irregular_fixed"): {
        "pid": [0.17],
        "pidnmpc": [0.054],
        "nmpc": [0.029],
        "snmpc": [0.031],
        "snmpc_an": [0.031],
    },
    (VDP, "irregular_fixed"): {
        "pid": [0.31],
        "pidnmpc": [0.16],
        "nmpc": [0.032],
        "snmpc": [0.036],
        "snmpc_an": [0.036],
    },
    (ARM, "step_fixed"): {
        "pid": [0.13, 0.13],
        "pidnmpc": [0.063, 0.056],
        "nmpc": [0.066, 0.040],
        "snmpc": [0.069, 0.111],
        "snmpc_an": [0.069, 0.124],
    },
    (ARM, "irregular_fixed"): {
        "pid": [0.21, 0.26],
        "pidnmpc": [0.11, 0.064],
        "nmpc": [0.069, 0.028],
        "snmpc": [0.096, 0.104],
        "snmpc_an": [0.088, 0.076],
    },
}
# Ours, measured in the same terms (seed 0).
OURS = {
    (PEND, "irregular_fixed"): {
        "pid": [0.1715],
        "pidnmpc": [0.0381],
        "nmpc": [0.0259],
        "snmpc": [0.0359],
        "snmpc_an": [0.0358],
    },
    (VDP, "irregular_fixed"): {
        "pid": [0.3158],
        "pidnmpc": [0.0491],
        "nmpc": [0.0246],
        "snmpc": [0.0315],
        "snmpc_an": [0.0319],
    },
    (ARM, "step_fixed"): {
        "pid": [0.1344, 0.1335],
        "pidnmpc": [0.0617, 0.0481],
        "nmpc": [0.0593, 0.0309],
        "snmpc": [0.0610, 0.0342],
        "snmpc_an": [0.0613, 0.0333],
    },
    (ARM, "irregular_fixed"): {
        "pid": [0.2156, 0.2730],
        "pidnmpc": [0.0745, 0.0674],
        "nmpc": [0.0627, 0.0320],
        "snmpc": [0.0641, 0.0397],
        "snmpc_an": [0.0635, 0.0416],
    },
}


@pytest.mark.parametrize("case", list(PROTOTYPE), ids=lambda c: f"{c[0].split('/')[1]}-{c[1]}")
def test_against_the_prototype(case):
    """PID reproduces the prototype (it cross-checks plants, gains and references: the prototype's two
    digits allow +-4 %, plus 2 % slack); every MPC scheme is within 10 % of our measured value and never
    more than 20 % worse than the prototype (SnMPC on the pendulum, nMPC's and PIDnMPC's arm joint 2 on
    irregular are the cases where we are worse, by 16 %, 14 % and 5 %)."""
    env_id, reference = case
    params = gym.make(env_id).unwrapped.params
    wrong = gym.make(env_id).unwrapped.plant.scaled_params(params, 1.2)
    for key, proto in PROTOTYPE[case].items():
        name, options = ("snmpc", {"sensitivity": "analytic"}) if key == "snmpc_an" else (key, {})
        if agents.default_horizon(name) is not None:  # the prototype's configuration: the configs' own N
            options["horizon"] = agents.default_horizon(name)
        y, r, *_ = episode(env_id, name, reference=reference, model_params=None if name == "pid" else wrong, **options)
        rmse = np.sqrt(np.mean((y - r) ** 2, axis=0))
        if key == "pid":
            np.testing.assert_allclose(rmse, proto, rtol=0.06, err_msg=key)
        else:
            assert np.all(rmse <= 1.1 * np.array(OURS[case][key])), (key, rmse)
            assert np.all(rmse <= 1.2 * np.array(proto)), (key, rmse, proto)


# Offset over the last second of the step with a 20 % wrong model, as a fraction of the step. Van der
# Pol's mu cannot cause a static offset (u = k x holds x for any mu), so its stiffness k is made wrong.
OFFSET_FIELD = {PEND: "m", VDP: "k", ARM: "m2"}


def step_offset(env_id, name, **options):
    env = gym.make(env_id)
    plant, params = env.unwrapped.plant, env.unwrapped.params
    wrong = plant.scaled_params(params, 1.2, OFFSET_FIELD[env_id])
    y, r, _, terminated, flags = episode(env_id, name, reference="step_fixed", model_params=wrong, **options)
    assert not terminated and not any(flags)
    return np.abs(np.mean(y[-100:] - r[-100:], axis=0)) / np.array(plant.references.step_size)


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("name", ["nmpc", "snmpc"])
def test_offset_free_with_a_wrong_model_thanks_to_the_disturbance_estimate(env_id, name):
    # measured: 0.000 with the estimate; without it 0.0017-0.028 of the step (negative control)
    assert np.all(step_offset(env_id, name) < 1e-4)
    assert np.all(step_offset(env_id, name, disturbance_gain=0.0) > 1e-3)


def shift_without_correction(pred, y_m):
    """dmc_core._shift_and_correct without Eq. 5's correction: the fixed-model DMC's phi switched off."""
    pred[:-1] = pred[1:].copy()


@pytest.mark.parametrize("env_id", IDS)
def test_pidnmpc_is_offset_free_with_a_wrong_model(env_id, monkeypatch):
    # measured max over outputs, as a fraction of the step: 1.1e-5 to 1.4e-4 with the defaults; with ki = 0 the
    # DMC bias phi alone removes the offset (<= 2.5e-8); with ki = 0 and phi switched off (negative control) the
    # wrong model leaves 0.021-0.19
    assert np.all(step_offset(env_id, "pidnmpc") < 5e-4)
    p_d = PIDGains(ki=0.0)
    assert np.all(step_offset(env_id, "pidnmpc", pid=p_d) < 1e-6)
    monkeypatch.setattr(agents.dmc_core, "_shift_and_correct", shift_without_correction)
    assert np.max(step_offset(env_id, "pidnmpc", pid=p_d)) > 1e-2


# Worst-output nRMSE on "irregular_fixed" with the 20 % wrong model (the harness's mismatch field), measured.
IRREGULAR_MISMATCH = {  # measured at the per-plant default horizons
    PEND: {"nmpc": 0.0341, "snmpc": 0.0307, "pidnmpc": 0.0867},
    VDP: {"nmpc": 0.1966, "snmpc": 0.3163, "pidnmpc": 0.1117},
    ARM: {"nmpc": 0.0365, "snmpc": 0.0346, "pidnmpc": 0.0988},
}


@pytest.mark.parametrize("env_id", IDS)
def test_tracking_with_a_wrong_model(env_id):
    env = gym.make(env_id)
    wrong = env.unwrapped.plant.scaled_params(env.unwrapped.params, 1.2, OFFSET_FIELD[env_id])
    for name, measured in IRREGULAR_MISMATCH[env_id].items():
        y, r, _, terminated, _ = episode(env_id, name, model_params=wrong)
        assert not terminated and worst_nrmse(y, r) <= 1.1 * measured, name


def phi_passed_to_the_move(name, steps=30, **options):
    """(phi, phi_h) of each sample: the model correction and the horizon's correction the move law received."""
    env = gym.make(PEND, reference="irregular_fixed")
    wrong = dataclasses.replace(PendulumParams(), m=1.2)  # a wrong model, so phi moves from sample to sample
    agent = agents.make(name, env, model_params=wrong, **options)
    seen = []
    update, move = agent.correction.update, agents.nmpc.adaptive_move

    def recording_update(x):
        d, phi = update(x)
        seen.append([phi.copy()])
        return d, phi

    def recording_move(*args):
        seen[-1].append(np.array(args[3]))
        return move(*args)

    agent.correction.update = recording_update
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(agents.nmpc, "adaptive_move", recording_move)
        for _ in range(steps):
            obs, *_ = env.step(agent.act(obs))
    return seen


@pytest.mark.parametrize("name", ["nmpc", "snmpc"])
def test_phi_trend_extrapolates_the_correction_over_the_horizon(name):
    seen = phi_passed_to_the_move(name, phi_trend=True)
    j = np.arange(1, seen[0][1].shape[0] + 1)[:, None]
    assert np.array_equal(seen[0][1], np.broadcast_to(seen[0][0], seen[0][1].shape))  # no previous phi yet
    for (phi_prev, _), (phi, phi_h) in zip(seen[:-1], seen[1:], strict=True):
        np.testing.assert_allclose(phi_h, phi + j * (phi - phi_prev), rtol=0, atol=1e-15)
    assert max(np.ptp(phi_h) for _, phi_h in seen[1:]) > 1e-6  # the trend is not zero here
    # negative control: without the option every horizon step gets the current phi
    for phi, phi_h in phi_passed_to_the_move(name):
        assert np.array_equal(phi_h, np.broadcast_to(phi, phi_h.shape))


def test_phi_trend_keeps_the_tracking():
    # measured on the pendulum with a 20 % wrong mass: irregular 0.0307 (SnMPC) and 0.0341 (nMPC) with and
    # without the trend (their difference < 1e-4): the correction changes slowly on these references
    wrong = dataclasses.replace(PendulumParams(), m=1.2)
    for name, measured in (("snmpc", 0.0307), ("nmpc", 0.0341)):
        y, r, _, terminated, _ = episode(PEND, name, model_params=wrong, phi_trend=True)
        assert not terminated and worst_nrmse(y, r) < 1.1 * measured, name


def test_adaptive_pidnmpc_beats_the_fixed_model():
    # Van der Pol "random" (jumps of up to 2): the fixed closed-loop model breaks down when its setpoints wind up
    # against the saturated PID (setpoint_windup=True; measured nRMSE 6.22 and 6.02 on seeds 0 and 1); holding
    # them (the default) keeps it near (2.00 and 0.595), re-simulating the closed loop does better (0.96 and 0.27)
    for seed in (0, 1):
        y, r, *_ = episode(VDP, "pidnmpc", reference="random", seed=seed, setpoint_windup=True)
        windup = worst_nrmse(y, r)
        y, r, *_ = episode(VDP, "pidnmpc", reference="random", seed=seed)
        held = worst_nrmse(y, r)
        y, r, _, term, flags = episode(VDP, "pidnmpc", reference="random", seed=seed, adaptive=True)
        assert not term and not any(flags)
        assert worst_nrmse(y, r) < 0.2 * windup and worst_nrmse(y, r) < 0.6 * held and worst_nrmse(y, r) < 1.1
        assert held < 0.4 * windup
    # and on the arm (irregular 0.147 -> 0.118, sine 0.148 -> 0.125, measured)
    for reference, adaptive_measured in (("irregular_fixed", 0.118), ("sine_fixed", 0.125)):
        y, r, *_ = episode(ARM, "pidnmpc", reference=reference)
        fixed = worst_nrmse(y, r)
        y, r, *_ = episode(ARM, "pidnmpc", reference=reference, adaptive=True)
        adaptive = worst_nrmse(y, r)
        assert adaptive < 0.9 * fixed and adaptive <= 1.05 * adaptive_measured, (reference, fixed, adaptive)


def horizon_of_agent(agent) -> int:
    """The prediction horizon [periods] an agent was built with (its tuning's or its config's)."""
    return (getattr(agent, "tuning", None) or agent.cfg).horizon


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("name", ["nmpc", "snmpc", "pidnmpc", "gnmpc"])
def test_default_horizons_come_from_the_plant_in_seconds(env_id, name):
    env = gym.make(env_id)
    plant = env.unwrapped.task.plant
    # every shipped plant names its MPC agents' horizons, but PIDnMPC on Van der Pol (none holds there)
    assert name in plant.horizons or (name, plant.name) == ("pidnmpc", "vanderpol")
    seconds = plant.horizons.get(name, agents.default_horizon(name) * agents.FALLBACK_DT)
    assert agents.default_horizon_s(name, plant) == seconds
    assert horizon_of_agent(agents.make(name, env)) == round(seconds / 0.01)
    assert horizon_of_agent(agents.make(name, env, horizon=7)) == 7  # an explicit horizon wins
    # at another control period the horizon stays the same in seconds
    slow = gym.make(env_id, dt=0.02)
    assert horizon_of_agent(agents.make(name, slow)) == max(1, round(seconds / 0.02))


def test_a_plant_without_horizons_falls_back_to_the_configs_default():
    """Negative control: the same plant record without ``horizons`` gives the configs' own N (in periods of
    agents.FALLBACK_DT), on the example plant as on a copy of Van der Pol."""
    from tests.example_plant import SPRING  # an own plant: no horizons

    vdp = gym.make(VDP).unwrapped.task.plant
    bare = dataclasses.replace(vdp, horizons={})
    for name in ("nmpc", "snmpc", "pidnmpc", "gnmpc", "rti", "nlmpc"):
        n = agents.default_horizon(name)
        assert agents.default_horizon_s(name, SPRING) == agents.default_horizon_s(name, bare) == n * agents.FALLBACK_DT
    assert agents.default_horizon_s("pid", vdp) is None and agents.default_horizon_s("ppo", vdp) is None


@pytest.mark.parametrize("bad", [{"nmpc": -0.2}, {"nmpc": 0.0}, {"nmpc": float("nan")}, {3: 0.2}, [("nmpc", 0.2)]])
def test_plant_horizons_are_validated(bad):
    vdp = gym.make(VDP).unwrapped.task.plant
    with pytest.raises(ValueError, match="horizons"):
        dataclasses.replace(vdp, horizons=bad)


def test_pidnmpc_holds_its_setpoints_while_the_pid_saturates():
    """A chirp that saturates the pendulum's input, the true mass 30 % above the model's: with setpoint windup the
    linear closed-loop model keeps moving the PID setpoint while the PID is saturated, and the pendulum falls over
    (measured: max |theta| 4.41 rad, nRMSE 4.09); holding the setpoint (the default) keeps it up (max |theta| 0.81
    rad, nRMSE 1.06; nMPC 0.55 rad, 0.59). Asserted: held below 1 rad, windup above 3 rad (the negative control)."""
    from nmpc_gym.evaluation.episode import rollout

    env = gym.make(PEND, reference="chirp", params=dataclasses.replace(PendulumParams(), m=1.3))
    worst = {}
    for windup in (False, True):
        agent = agents.make("pidnmpc", env, model_params=PendulumParams(), setpoint_windup=windup)
        ep = rollout(env, agent, 0)
        worst[windup] = float(np.abs(ep.outputs).max())
    assert worst[False] < 1.0 and worst[True] > 3.0, worst

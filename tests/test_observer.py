"""The state estimator and delay compensation of the model-based agents (``agents.observer``)."""

import copy
import dataclasses
import pickle

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import agents
import nmpc_gym  # noqa: F401  (registers the envs)
from agents.observer import POSITION_NOISE, EstimatorTuning, Observer
from nmpc_gym.plants import PendulumParams
from nmpc_gym.realism import Realism

ARM, PEND = "nmpc_gym/TwoLinkArm-v0", "nmpc_gym/InvertedPendulum-v0"
SEEDS = (0, 1, 2)


class Encoder(gym.ObservationWrapper):
    """A rig on today's env: positions quantised at ``counts`` per revolution, velocities replaced by backward
    differences of the quantised positions (0 at the first sample of an episode)."""

    def __init__(self, env: gym.Env, counts: int | None = 4096) -> None:
        super().__init__(env)
        task = env.unwrapped.task
        self.vel = list(task.plant.velocity_index)
        self.pos = [i for i in range(task.nx) if i not in self.vel]
        self.q = None if counts is None else 2 * np.pi / counts
        self.dt = task.dt
        self.prev: np.ndarray | None = None
        self.true: np.ndarray | None = None  # the true state of the last observation

    def reset(self, **kwargs):
        self.prev = None
        return super().reset(**kwargs)

    def observation(self, obs):
        obs = np.array(obs, dtype=np.float64)
        self.true = obs[: len(self.pos) + len(self.vel)].copy()
        p = obs[self.pos] if self.q is None else np.round(obs[self.pos] / self.q) * self.q
        obs[self.vel] = np.zeros(len(self.vel)) if self.prev is None else (p - self.prev) / self.dt
        obs[self.pos] = p
        self.prev = p
        return obs


def rollout(agent, env, seed):
    """(inputs (T, nu), mean stage cost) of one episode."""
    obs, _ = env.reset(seed=seed)
    agent.reset(seed=seed)
    U, cost = [], 0.0
    while True:
        u = agent.act(obs)
        U.append(u)
        obs, reward, terminated, truncated, _ = env.step(u)
        cost -= reward
        if terminated or truncated:
            return np.array(U), cost / len(U)


def total_variation(U):
    """sum_i |u_k,i - u_k-1,i| per step."""
    return float(np.abs(np.diff(U, axis=0)).sum() / (len(U) - 1))


# -- the Kalman gain against the discrete Riccati equation -----------------------------------------
@pytest.mark.parametrize("g", [0.0, 9.81], ids=["linear", "upright-at-rest"])
def test_ekf_gain_converges_to_the_riccati_solution(g):
    """On the pendulum with g = 0 (linear) and the upright pendulum at rest (x = 0, u = 0: the EKF linearises at
    the origin every sample), the EKF's gain converges to the steady-state Kalman gain of the exact ZOH
    discretisation (scipy's expm) from scipy.linalg.solve_discrete_are."""
    params = PendulumParams(g=g)
    env = gym.make(PEND, params=params)
    task = env.unwrapped.task
    tuning = EstimatorTuning(estimator="kalman", position_noise=1e-6, process_noise=0.02)
    obs = Observer(task.make_model(params), task, tuning)
    x0 = np.zeros(2)
    for _ in range(3000):
        obs.estimate(x0, {})
        obs.record(np.zeros(1))
    m, l, b = params.m, params.l, params.b
    A = np.array([[0.0, 1.0], [g / l, -b / (m * l * l)]])
    B = np.array([[0.0], [1.0 / (m * l * l)]])
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * task.dt)
    Ad, Bd = M[:2, :2], M[:2, 2:]
    H = np.array([[1.0, 0.0]])

    def kalman_gain(process_noise):
        Q = Bd @ Bd.T * (process_noise * task.u_max[0]) ** 2
        P = scipy.linalg.solve_discrete_are(Ad.T, H.T, Q, np.array([[1e-6]]))  # the prior covariance
        return P @ H.T / (H @ P @ H.T + 1e-6)

    K = kalman_gain(0.02)
    assert obs.K is not None
    np.testing.assert_allclose(obs.K, K, rtol=1e-5)
    # the comparison can tell: another process noise gives another gain, far outside the tolerance
    assert np.abs(kalman_gain(0.04) - K).max() > 100 * 1e-5 * np.abs(K).max()
    np.testing.assert_allclose(obs.x, 0.0, atol=1e-12)


# -- velocity estimates ------------------------------------------------------------------------------
def test_kalman_reconstructs_the_velocity_from_clean_positions():
    """Clean positions, the observed velocities replaced by backward differences of them: the EKF's velocities
    (it reads only the positions) along the closed-loop trajectory of gnmpc on the arm, seeds 0 and 1.

    Measured worst error [rad/s] after 0.2 s / 0.5 s: perfect model 1.4e-7 / 1.3e-9 (the differences 0.195 /
    0.048: they lag half a period, the negative control); the model's m2 1.2x the true one 0.23 / 0.12 (the
    differences 0.23 / 0.055: on a clean rig a wrong model costs the filter more than differencing does; the
    filter pays off on quantised positions, below). Stated bounds: 1e-5 after 0.2 s and 0.2 after 0.5 s, at
    process_noise=0.01 (where they were measured; the default 0.005 trusts the wrong model more: 0.28)."""
    env = Encoder(gym.make(ARM, reference="sine", duration=1.5), counts=None)
    wrong = dataclasses.replace(env.unwrapped.params, m2=1.2 * env.unwrapped.params.m2)
    for model_params, start, bound in ((None, 20, 1e-5), (wrong, 50, 0.2)):
        agent = agents.make("gnmpc", env, estimator="kalman", model_params=model_params, process_noise=0.01)
        for seed in (0, 1):
            obs, _ = env.reset(seed=seed)
            agent.reset()
            err_ekf, err_diff = [], []
            for k in range(150):
                u = agent.act(obs)
                if k >= start:
                    err_ekf.append(np.abs(agent.observer.x[2:] - env.true[2:]).max())
                    err_diff.append(np.abs(obs[2:4] - env.true[2:]).max())
                obs, *_ = env.step(u)
            assert max(err_ekf) < bound, (model_params, seed, max(err_ekf))
            assert max(err_diff) > 0.01  # the observed velocities are not what the filter returns


def test_quantised_encoder_gnmpc_chatter_and_the_kalman_fix():
    """gnmpc on the package's own rig (the arm with 4096-count encoders and differenced velocities; the values below
    were measured with this file's Encoder wrapper and hold on the rig within the same tolerance): the input total
    variation per
    step, measured (seeds 0-2, 2 s of "sine"): estimator="none" 73.0, 77.6, 72.2 N m (the negative control),
    "kalman" 3.54, 3.58, 3.16 N m (2.67, 2.65, 2.25 on the clean env); the mean cost 0.48 -> 0.135.
    Asserted: each within 25 % of the measured values, and kalman below a tenth of none."""
    env = gym.make(ARM, reference="sine", duration=2.0, realism=Realism(encoder_counts=4096, velocity="difference"))
    tv, cost = {}, {}
    for est in ("none", "kalman"):
        agent = agents.make("gnmpc", env, estimator=est)
        runs = [rollout(agent, env, s) for s in SEEDS]
        tv[est] = np.array([total_variation(U) for U, _ in runs])
        cost[est] = np.array([c for _, c in runs])
    np.testing.assert_allclose(tv["none"], [73.0, 77.6, 72.2], rtol=0.25)
    np.testing.assert_allclose(tv["kalman"], [3.54, 3.58, 3.16], rtol=0.25)
    assert (tv["kalman"] < tv["none"] / 10).all()
    assert cost["kalman"].mean() < 0.5 * cost["none"].mean()


# -- delay compensation -------------------------------------------------------------------------------
def test_delay_compensation_on_the_grid_tracks_better():
    """latency=0.02 (2 periods): gnmpc's mean stage cost on the arm (seeds 0-2, 2 s of "sine"), measured
    1.621, 1.585, 1.524 without compensation, 0.161, 0.099, 0.170 with delay_compensation=0.02 (as good as
    without latency: 0.150, 0.094, 0.161)."""
    env = gym.make(ARM, reference="sine", duration=2.0, latency=0.02)
    cost = {}
    for dc in (0.0, 0.02):
        agent = agents.make("gnmpc", env, delay_compensation=dc, estimator="none")
        cost[dc] = np.array([rollout(agent, env, s)[1] for s in SEEDS])
    np.testing.assert_allclose(cost[0.0], [1.621, 1.585, 1.524], rtol=0.2)
    np.testing.assert_allclose(cost[0.02], [0.161, 0.099, 0.170], rtol=0.2)
    assert (cost[0.02] < cost[0.0] / 5).all()


@pytest.mark.parametrize("latency", [0.02, 0.015], ids=["on-grid", "fractional"])
def test_kalman_with_the_latency_is_exact_on_a_perfect_model(latency):
    """With a perfect model and clean measurements the EKF's one-period prediction, made with the inputs the
    latency applied over the period (a fractional latency as two RK4 segments), is the env's next state: the
    estimate equals the observed state up to rounding (measured <= 2e-15). Without delay_compensation the
    filter assumes the last input applied and its estimate is off (the negative control; the actions are not
    compared: gnmpc's QP turns a 1e-17 difference of the state into 1e-5 of the input)."""
    env = gym.make(ARM, reference="sine", duration=0.5, latency=latency)
    worst = {}
    for dc in (latency, 0.0):
        agent = agents.make("gnmpc", env, delay_compensation=dc, estimator="kalman")
        obs, _ = env.reset(seed=0)
        agent.reset()
        errors = []
        for _ in range(50):
            u = agent.act(obs)
            errors.append(np.abs(agent.observer.x - obs[:4]).max())
            obs, *_ = env.step(u)
        worst[dc] = max(errors)
    assert worst[latency] < 1e-12
    assert worst[0.0] > 1e-3


# -- the default is today's behaviour; options and lifecycle ---------------------------------------------
@pytest.mark.parametrize("name", ["nmpc", "gnmpc", "dmc"])
def test_estimator_none_is_bit_for_bit_todays_agent(name):
    env = Encoder(gym.make(ARM, reference="sine", duration=0.5))
    today = agents.make(name, env)
    given = agents.make(name, env, estimator="none", delay_compensation=0.0)
    assert today.observer is None and given.observer is None
    a, _ = rollout(today, env, 0)
    b, _ = rollout(given, env, 0)
    assert np.array_equal(a, b)
    kal, _ = rollout(agents.make(name, env, estimator="kalman"), env, 0)
    assert not np.array_equal(a, kal)  # the rig's differences make a difference (the comparison can tell)


def test_every_model_based_agent_takes_the_options():
    for name in agents.AGENT_NAMES:
        opts = set(agents.options_of(name))
        wanted = {"estimator", "delay_compensation", "position_noise", "process_noise"}
        assert wanted <= opts if agents.is_model_based(name) else not wanted & opts, name
    exact = EstimatorTuning(estimator="kalman").resolve(gym.make(PEND).unwrapped.task)
    assert exact.position_noise == pytest.approx((2 * np.pi / 4096) ** 2 / 12) == POSITION_NOISE


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"estimator": "ukf"}, r"estimator must be one of \['auto', 'none', 'kalman', 'offset_free'\], got 'ukf'"),
        ({"delay_compensation": -1}, "delay_compensation must be >= 0, got -1"),
        ({"position_noise": 0}, "position_noise must be > 0, got 0"),
        ({"process_noise": float("nan")}, "process_noise must be a finite real number, got nan"),
        ({"estimator": "kalman", "observer": EstimatorTuning()}, "give observer= or its fields"),
    ],
)
def test_bad_values_are_refused(options, message):
    env = gym.make(PEND)
    with pytest.raises(ValueError, match=message):
        agents.make("gnmpc", env, **options)


def test_not_for_the_agents_without_a_model():
    with pytest.raises(ValueError, match="unknown option.*estimator"):
        agents.make("pid", gym.make(PEND), estimator="kalman")


def test_reset_restarts_the_filter_and_a_bad_estimate_never_leaves():
    env = Encoder(gym.make(ARM, reference="sine", duration=0.3))
    agent = agents.make("gnmpc", env, estimator="kalman", delay_compensation=0.015)
    first, _ = rollout(agent, env, 1)
    assert agent.observer.x is not None and agent.observer.hist.any()
    agent.reset()
    assert agent.observer.x is None and not agent.observer.hist.any()
    again, _ = rollout(agent, env, 1)
    assert np.array_equal(first, again)
    clone = pickle.loads(pickle.dumps(agent))
    copy.deepcopy(agent)
    obs, _ = env.reset(seed=2)
    agent.reset()
    clone.reset()
    agent.act(obs)
    obs, *_ = env.step(agent.act(obs))
    agent.observer.P[:] = np.nan  # a filter gone wrong
    u = agent.act(obs)
    assert np.isfinite(u).all() and agent.last_info["estimator_reset"] is True
    assert np.isfinite(agent.observer.x).all()
    assert agent.act(obs) is not None and agent.last_info["estimator_reset"] is False


# -- estimator="auto": the declared sensing decides ------------------------------------------------------------
MODEL_BASED = [n for n in agents.AGENT_NAMES if agents.is_model_based(n) and n not in ("nlmpc", "rti")]


@pytest.mark.parametrize("name", MODEL_BASED)
def test_auto_on_exact_sensing_builds_no_observer_and_acts_bit_for_bit(name):
    """The ideal envs declare exact sensing: the default builds no estimator and acts exactly as state feedback
    (``estimator="none"``), bit for bit; the negative control: the Kalman filter changes the actions there too
    (the comparison can tell)."""
    env = gym.make(ARM, reference="sine", duration=0.3)
    default = agents.make(name, env)
    assert default.observer is None and default.observer_tuning.estimator == "none"
    assert default.observer_tuning.delay_compensation == 0.0
    a, _ = rollout(default, env, 0)
    b, _ = rollout(agents.make(name, env, estimator="none", delay_compensation=0.0), env, 0)
    assert np.array_equal(a, b)
    c, _ = rollout(agents.make(name, env, estimator="kalman", position_noise=1e-4), env, 0)
    assert not np.array_equal(a, c)


def test_auto_on_a_rig_builds_the_declared_estimator():
    """A rig id declares quantised positions, difference velocities and its loop latency: the default is the
    plant's estimator (Kalman) with the position noise of the declared quantum and delay compensation over the
    declared delay; explicit options override each."""
    env = gym.make("nmpc_gym/TwoLinkArmRig-v0", reference="sine", duration=0.3)
    sensing = env.unwrapped.task.sensing
    agent = agents.make("nmpc", env)
    tuning = agent.observer_tuning
    assert agent.observer is not None and tuning.estimator == "kalman"
    assert tuning.delay_compensation == pytest.approx(sensing.delay(0.01)) == pytest.approx(0.003)
    assert tuning.position_noise == pytest.approx((2 * np.pi / 4096) ** 2 / 12)
    assert np.isfinite(rollout(agent, env, 0)[0]).all()
    naive = agents.make("nmpc", env, estimator="none", delay_compensation=0.0)
    assert naive.observer is None
    only_delay = agents.make("nmpc", env, estimator="none")
    assert only_delay.observer is not None and only_delay.observer_tuning.delay_compensation == pytest.approx(0.003)


def test_auto_compensates_the_latency_keyword():
    """``gym.make(..., latency=T)`` declares T: the default compensates it (a Kalman filter and T ahead)."""
    env = gym.make(ARM, reference="sine", duration=0.3, latency=0.02)
    tuning = agents.make("gnmpc", env).observer_tuning
    assert (tuning.estimator, tuning.delay_compensation) == ("kalman", pytest.approx(0.02))


def test_a_plants_declared_estimator_choice_is_used():
    """``Plant.estimators`` names the estimator per agent (picked by measurement); an agent it does not name takes
    the Kalman filter."""
    env = gym.make(ARM, latency=0.01)
    task = env.unwrapped.task
    plant = dataclasses.replace(task.plant, estimators={"nmpc": "none"})
    task = dataclasses.replace(task, plant=plant)
    assert EstimatorTuning().resolve(task, "nmpc").estimator == "none"
    assert EstimatorTuning().resolve(task, "gnmpc").estimator == "kalman"
    with pytest.raises(ValueError, match="resolve"):
        _ = EstimatorTuning().active


# -- the offset-free filter -------------------------------------------------------------------------------------
def test_offset_free_filter_estimates_a_constant_input_disturbance():
    """A constant input disturbance of 2 N m on the pendulum (sine, 3 s, clean measurements): the offset-free
    filter's d converges to it (the independent reference: the env's injected value; measured 2.0000), and nMPC
    with it tracks as with exact state feedback (RMSE after 1 s, measured 0.000684 both). The plain Kalman filter,
    whose model lacks d, is biased (the negative control: d 2.027, RMSE 0.0142, 20x worse)."""
    env = gym.make(PEND, reference="sine", input_disturbance=2.0, duration=3.0)
    rmse = {}
    for est in ("none", "kalman", "offset_free"):
        agent = agents.make("nmpc", env, estimator=est)
        obs, _ = env.reset(seed=0)
        agent.reset()
        err = []
        for k in range(300):
            obs, _, _, _, info = env.step(agent.act(obs))
            if k >= 100:
                err.append(info["output"][0] - info["reference"][0])
        rmse[est] = float(np.sqrt(np.mean(np.square(err))))
        if est == "offset_free":
            assert agent.observer.d == pytest.approx([2.0], abs=0.01)
            assert agent.correction.d is agent.observer.d or np.array_equal(agent.correction.d, agent.observer.d)
    assert rmse["offset_free"] == pytest.approx(rmse["none"], rel=0.05)
    assert rmse["kalman"] > 5 * rmse["offset_free"], rmse


def test_offset_free_needs_an_agent_with_a_disturbance_estimate():
    for name in ("pidnmpc", "dmc"):
        with pytest.raises(ValueError, match="offset_free.*has none"):
            agents.make(name, gym.make(PEND), estimator="offset_free")
    with pytest.raises(ValueError, match="disturbance_noise must be > 0, got 0"):
        agents.make("nmpc", gym.make(PEND), estimator="offset_free", disturbance_noise=0)

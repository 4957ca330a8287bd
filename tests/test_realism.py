"""The rig (``realism=``): each effect against an independent reference (an analytic answer, Pinocchio, SciPy), the
single env against the batch bit for bit, the ideal env unchanged, bad values refused."""

from __future__ import annotations

import copy
import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import curve_fit
from scipy.signal import lfilter

import nmpc_gym
from nmpc_gym import realism as rigs
from nmpc_gym.dynamics import Model
from nmpc_gym.envs.step import StepRows
from nmpc_gym.plants import ARM as ARM_PLANT
from nmpc_gym.plants.arm import ARM_RIG, ArmParams
from nmpc_gym.plants.arm_pinocchio import PinocchioArm
from nmpc_gym.plants.pendulum import PendulumParams
from nmpc_gym.realism import Realism

PEND, ARM, VDP = "nmpc_gym/InvertedPendulum-v0", "nmpc_gym/TwoLinkArm-v0", "nmpc_gym/VanDerPol-v1"
FREE = PendulumParams(g=0.0, b=0.0)  # theta'' = u / (m l^2): a double integrator


def free_run(realism: Realism, torque: float, steps: int, params: PendulumParams = FREE, **kw):
    """States (info["state"]) and observations of the pendulum without gravity or friction from rest under a
    constant torque."""
    env = gym.make(PEND, params=params, realism=realism, reference="step_fixed", **kw).unwrapped
    obs, _ = env.reset(seed=0, options={"initial_state": np.zeros(2)})
    states, observations = [], [obs]
    for _ in range(steps):
        obs, _, _, _, info = env.step(np.array([torque]))
        states.append(info["state"])
        observations.append(obs)
    return env, np.array(states), np.array(observations)


def test_first_order_lag_matches_its_analytic_step_response():
    tau, c, steps = 0.02, 2.0, 30
    _, x, _ = free_run(Realism(actuator_lag=tau), c, steps)
    t = 0.01 * np.arange(1, steps + 1)
    theta = c * (t**2 / 2 - tau * t + tau**2 * (1 - np.exp(-t / tau)))  # m l^2 = 1
    omega = c * (t - tau * (1 - np.exp(-t / tau)))
    # the lag is solved exactly at RK4's stage times; the plant's RK4 error: measured 2e-8 (angle), 5e-8 (speed)
    assert np.max(np.abs(x[:, 0] - theta)) < 1e-7 and np.max(np.abs(x[:, 1] - omega)) < 1e-6
    _, x0, _ = free_run(Realism(max_substep=0.005), c, steps)  # negative control: no lag
    assert np.max(np.abs(x0[:, 1] - omega)) > 0.5 * c * tau


def test_latency_is_exact_off_the_integration_grid():
    c, lat = 1.0, 0.002  # 0.4 of the 5 ms sub-step: the old rounding gave none
    _, x, _ = free_run(Realism(latency=lat), c, 20)
    t = 0.01 * np.arange(1, 21)
    assert np.max(np.abs(x[:, 0] - c * (t - lat) ** 2 / 2)) < 1e-12  # RK4 is exact on a quadratic
    _, x3, _ = free_run(Realism(latency=0.003), c, 20)
    assert np.max(np.abs(x3[:, 0] - x[:, 0])) > 1e-4  # 1 ms more is seen


def test_encoder_quantises_the_positions_within_half_a_count():
    counts = 4096
    q = 2 * np.pi / counts
    _, x, obs = free_run(Realism(encoder_counts=counts), 0.37, 60)
    measured = obs[1:, 0]
    assert np.allclose(measured / q, np.round(measured / q), atol=1e-9)  # on the encoder's levels
    err = np.abs(measured - x[:, 0])
    assert err.max() <= q / 2 + 1e-12 and err.max() > 0.2 * q  # within half a count, and not exact
    assert np.array_equal(obs[1:, 1], x[:, 1])  # velocities stay true unless asked


def test_difference_velocity_of_a_known_trajectory_and_its_low_pass():
    a, dt, steps = 0.8, 0.01, 40
    _, x, obs = free_run(Realism(velocity="difference"), a, steps)
    t = dt * np.arange(1, steps + 1)
    # theta = a t^2 / 2, so the backward difference is a (t - dt / 2) exactly (the first sample has no past: 0)
    assert obs[0, 1] == 0.0
    assert np.max(np.abs(obs[1:, 1] - a * (t - dt / 2))) < 1e-9
    fc = 10.0
    _, _, low = free_run(Realism(velocity="difference", velocity_cutoff=fc), a, steps)
    alpha = math.exp(-2 * math.pi * fc * dt)
    raw = np.concatenate([[0.0], a * (t - dt / 2)])
    ref = lfilter([1 - alpha], [1, -alpha], raw)  # SciPy's first-order filter of the same differences
    assert np.max(np.abs(low[:, 1] - ref)) < 1e-9


def test_flexible_joint_oscillates_at_its_analytic_natural_frequency():
    K, J, steps = 50.0, 0.05, 600  # link inertia m l^2 = 1: omega = sqrt(K (1 / J + 1 / I)) = 32.4 rad/s
    rig = Realism(stiffness=K, armature=J)
    _, x, _ = free_run(rig, 0.5, steps)
    t = 0.01 * np.arange(1, steps + 1)
    # the link speed: the rigid-body ramp c t / (I + J) plus the joint mode
    wave = x[:, 1] - 0.5 * t / (1.0 + J)
    expected = math.sqrt(K * (1 / J + 1))
    (amp, w, ph, off), _ = curve_fit(lambda s, A, w, p, o: A * np.sin(w * s + p) + o, t, wave,
                                      p0=(wave.std() * 1.4, expected * 0.97, 0.0, 0.0))  # fmt: skip
    assert abs(abs(w) / expected - 1) < 1e-4  # measured 9e-9 (1 ms sub-steps)
    stiff = dict(stiffness=4 * K, armature=J)  # negative control: 4x stiffer, 2x the frequency
    _, x4, _ = free_run(Realism(**stiff), 0.5, steps)
    assert not np.allclose(x4[:, 1], x[:, 1], atol=1e-3)


def test_stribeck_friction_breakaway_and_coulomb_level():
    fc, ratio, vs, eps, b = 1.0, 1.5, 0.1, 0.005, 0.2
    f = lambda v: rigs.stribeck(v, fc, ratio, vs, eps, b)  # noqa: E731
    # far above the Stribeck velocity: Coulomb plus viscous; near zero: up to the static level
    assert abs(f(5.0) - (fc + b * 5.0)) < 1e-12
    v = np.linspace(1e-4, 0.5, 20001)
    peak = max(f(x) for x in v)
    assert ratio * fc * 0.95 < peak <= ratio * fc + b * 0.5  # the breakaway torque, about Fs
    assert f(-0.3) == -f(0.3)
    # on the env: a torque below the breakaway level creeps (the tanh smoothing), one above it accelerates
    rig = Realism(coulomb=fc, static_ratio=ratio, stribeck_velocity=vs, friction_smoothing=eps)
    _, below, _ = free_run(rig, 0.8 * ratio * fc, 100)
    _, above, _ = free_run(rig, 1.2 * ratio * fc, 100)
    assert abs(below[-1, 1]) < 0.02 and above[-1, 1] > 0.5  # measured 0.0055 and 0.71 rad/s after 1 s
    creep = eps * math.atanh(0.8 * ratio * fc / (ratio * fc))  # tanh(v / eps) Fs = u while v << vs
    assert abs(below[-1, 1] - creep) / creep < 0.15


def test_armature_against_pinocchio():
    """The rigid arm with reflected rotor inertia (no other effect) against Pinocchio's ABA with
    ``model.armature``: the rig's (I + B J) solve over the closed form agrees with an independent model."""
    J = (0.3, 0.15)
    env = gym.make(ARM, realism=Realism(armature=J)).unwrapped
    truth = PinocchioArm(ArmParams(), 0.01, 2)
    truth.model.armature = np.array(J)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(20):
        x0 = np.array([-np.pi / 2, 0.0, 0.0, 0.0]) + rng.uniform(-0.5, 0.5, 4)
        u = rng.uniform(-30, 30, 2)
        env.reset(seed=0, options={"initial_state": x0})
        _, _, _, _, info = env.step(u)
        worst = max(worst, float(np.max(np.abs(info["state"] - truth.step(x0, u)))))
    assert worst < 1e-9  # measured 3e-15
    plain = PinocchioArm(ArmParams(), 0.01, 2)
    assert np.max(np.abs(plain.step(x0, u) - info["state"])) > 1e-3  # the armature matters


def test_the_identified_arm_model_is_the_rigs_armature():
    """ArmParams(J1, J2) in M (the closed form an identified model predicts with) against the rig's armature
    effect ((I + B J) ddq = M^-1 (tau - h) from unit-torque differences): two independent implementations."""
    J = (0.3, 0.15)
    env = gym.make(ARM, realism=Realism(armature=J), dynamics="compiled").unwrapped
    model = Model(ARM_PLANT, ArmParams(J1=J[0], J2=J[1]), 0.01, 2)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(30):
        x0 = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)])
        u = rng.uniform(-60, 60, 2)
        env.reset(seed=0, options={"initial_state": x0})
        _, _, _, _, info = env.step(u)
        worst = max(worst, float(np.max(np.abs(info["state"] - model.step(x0, u)))))
    assert worst < 1e-12, worst
    assert np.max(np.abs(Model(ARM_PLANT, ArmParams(), 0.01, 2).step(x0, u) - info["state"])) > 1e-3


def test_jitter_stretches_the_integrated_period_by_the_drawn_amount():
    sigma, c, steps = 1e-3, 1.0, 50
    env = gym.make(PEND, params=FREE, realism=Realism(jitter=sigma), reference="step_fixed").unwrapped
    env.reset(seed=3, options={"initial_state": np.zeros(2)})
    rng = copy.deepcopy(env.np_random)  # the step's draws: one standard normal each
    for _ in range(steps):
        _, _, _, _, info = env.step(np.array([c]))
    periods = [0.01 + sigma * min(max(rng.standard_normal(), -3), 3) for _ in range(steps)]
    t = float(np.sum(periods))
    assert abs(info["state"][0] - c * t**2 / 2) < 1e-12
    assert abs(t - 0.01 * steps) > 1e-4  # the jitter moved the time


@pytest.mark.parametrize(
    "env_id, kw",
    [
        ("nmpc_gym/InvertedPendulumRig-v0", {"measurement_noise": 0.01, "input_disturbance": 1.0}),
        ("nmpc_gym/TwoLinkArmRig-v0", {"dynamics": "compiled", "reference": "sine"}),
        (ARM, {"dynamics": "compiled", "realism": "flexible", "latency": 0.013}),
        (ARM, {"dynamics": "compiled", "realism": "harsh", "reference": {"sine": 1.0, "step": 1.0}}),
        (VDP, {"realism": Realism(encoder_counts=1000, velocity="difference", velocity_cutoff=15.0, jitter=1e-3,
                                  latency=0.0123, sensor_delay=2, overrun_probability=0.1)}),
    ],
)  # fmt: skip
def test_batch_equals_single_env_bit_for_bit_with_every_effect(env_id, kw):
    n, duration = 3, 0.3  # short episodes: the autoresets redraw the rigs
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", duration=duration, **kw)
    singles = [gym.make(env_id, duration=duration, **kw).unwrapped for _ in range(n)]
    obs, info = vec.reset(seed=11)
    got = [e.reset(seed=11 + i) for i, e in enumerate(singles)]
    for i in range(n):
        assert obs[i].tobytes() == got[i][0].tobytes()
        assert info["realism"]["latency"][i] == got[i][1]["realism"]["latency"]
    rng = np.random.default_rng(0)
    high = vec.single_action_space.high
    pending = [False] * n
    for _ in range(75):
        U = rng.uniform(-1.2, 1.2, (n, len(high))) * high
        obs, reward, term, trunc, info = vec.step(U)
        for i, e in enumerate(singles):
            if pending[i]:  # next_step autoreset: the batch's env i reset itself with its own generator
                o, _ = e.reset()
                pending[i] = False
            else:
                o, r, te, tr, inf = e.step(U[i])
                assert r == reward[i] and te == term[i] and tr == trunc[i]
                assert inf["state"].tobytes() == info["state"][i].tobytes()
                pending[i] = te or tr
            assert o.tobytes() == obs[i].tobytes()


@pytest.mark.parametrize(
    "env_id, kw", [(PEND, {}), (VDP, {"measurement_noise": 0.02}), (ARM, {"dynamics": "compiled"})]
)
def test_the_rig_step_without_effects_is_the_ideal_step_bit_for_bit(env_id, kw):
    """A rig whose only setting is the env's own sub-step runs the compiled rig step with no effect: it must
    reproduce the ideal env's episodes bit for bit (the ideal env is the rig's special case)."""
    h = gym.make(env_id).unwrapped._h
    ideal = gym.make(env_id, reference="sine", **kw)
    rig = gym.make(env_id, reference="sine", realism=Realism(max_substep=h), **kw)
    assert rig.unwrapped.rig_plan is not None and ideal.unwrapped.rig_plan is None
    a, b = ideal.reset(seed=4)[0], rig.reset(seed=4)[0]
    assert a.tobytes() == b.tobytes()
    U = np.random.default_rng(1).uniform(-1, 1, (200, ideal.action_space.shape[0])) * ideal.action_space.high
    for u in U:
        (a, ra, *_), (b, rb, *_) = ideal.step(u), rig.step(u)
        assert a.tobytes() == b.tobytes() and ra == rb


@pytest.mark.parametrize("realism", [None, Realism(), "ideal", {}])
def test_realism_off_is_todays_env(realism):
    ref = gym.make(PEND, reference="irregular")
    env = gym.make(PEND, reference="irregular", realism=realism)
    assert env.unwrapped.rig_plan is None
    assert ref.reset(seed=2)[0].tobytes() == env.reset(seed=2)[0].tobytes()
    for k in range(50):
        assert ref.step(np.array([k * 0.1]))[0].tobytes() == env.step(np.array([k * 0.1]))[0].tobytes()


@pytest.mark.parametrize("env_id", nmpc_gym.RIG_IDS)
def test_rig_ids_report_a_draw_per_episode(env_id):
    """(Both env checkers run on the rig ids in tests/test_envs.py.)"""
    env = gym.make(env_id)
    _, info = env.reset(seed=0)
    _, info2 = env.reset(seed=1)
    assert info["realism"] != info2["realism"]  # a rig per episode, drawn by the seed
    assert env.reset(seed=0)[1]["realism"] == info["realism"]
    vec = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)  # the batch builds


def test_rig_draws_stay_in_their_ranges():
    env = gym.make("nmpc_gym/TwoLinkArmRig-v0").unwrapped
    draws = [env.reset(seed=s)[1]["realism"] for s in range(200)]
    for field, spec in ARM_RIG.ranges.items():
        pairs = spec if isinstance(spec[0], tuple) else [spec] * 2
        for j, (lo, hi) in enumerate(pairs):
            vals = np.array([d[field][j] if isinstance(d[field], tuple) else d[field] for d in draws], float)
            assert vals.min() >= lo - 1e-12 and vals.max() <= hi + 1e-12, field
            assert vals.max() - vals.min() > 0.5 * (hi - lo), field  # and they spread over it
    counts = np.array([d["encoder_counts"] for d in draws])
    assert np.array_equal(counts, np.round(counts)) and set(d["sensor_delay"] for d in draws) == {0, 1}


@pytest.mark.parametrize(
    "realism, match",
    [
        (Realism(actuator_lag=-0.01), r"actuator_lag must be >= 0, got -0.01"),
        (Realism(encoder_counts=2), r"encoder_counts must be 0 or >= 4"),
        (Realism(encoder_counts=-1), r"encoder_counts"),
        (Realism(jitter=0.004), r"jitter must be \[0, dt = 0.01 / 3\), got 0.004"),
        (Realism(backlash=0.01), "backlash of joint 0 needs a stiffness"),
        (Realism(stiffness=100.0), "needs the motor-side inertia"),
        (Realism(velocity="kalman"), r"velocity must be one of \['true', 'difference'\]"),
        (Realism(velocity_cutoff=10.0), "set velocity='difference'"),
        (Realism(velocity="difference", velocity_cutoff=60.0), r"velocity_cutoff must be \[0, 1 / \(2 dt = 0.01\)\)"),
        (Realism(sensor_delay=1.5), "sensor_delay must be an integer"),  # type: ignore[arg-type]
        (Realism(coulomb=(1.0, 2.0)), r"one value or 1 \(one per joint\)"),
        ("lab_rig", r"unknown realism preset 'lab_rig'; valid: \['ideal', 'lab', 'harsh', 'flexible', 'rig'\]"),
        ({"latncy": 0.01}, r"unknown realism fields \['latncy'\]"),
        ({"base": {}, "ranges": {"latency": (0.02, 0.01)}}, "needs low <= high"),
        (3.0, "realism must be None, a preset name"),
    ],
)  # fmt: skip
def test_bad_realism_is_refused_with_the_value_and_the_valid_range(realism, match):
    with pytest.raises(ValueError, match=match):
        gym.make(PEND, realism=realism)


def test_van_der_pol_takes_only_sensing_and_timing():
    with pytest.raises(ValueError, match=r"no joints for the effects \['actuator_lag'\]"):
        gym.make(VDP, realism=Realism(actuator_lag=0.001))
    with pytest.raises(ValueError, match="no rig record, so no 'lab' preset"):
        gym.make(VDP, realism="lab")
    gym.make(VDP, realism=Realism(encoder_counts=4096, velocity="difference", latency=0.003))


def test_queue_grows_with_the_harness_latency():
    """``set_latency`` (the harness's measured mode) may raise the latency past the queue's room."""
    env = gym.make(PEND, realism=Realism(latency=0.001)).unwrapped
    env.reset(seed=0)
    assert isinstance(env._rig, StepRows)
    room = env._rig.Q.shape[1]
    env.set_latency(0.2)
    assert env._rig.Q.shape[1] > room
    for _ in range(30):
        env.step(np.array([1.0]))  # 20 periods of commands wait: no overflow
    assert env.queued_inputs >= 19


def test_an_overtaken_command_is_never_applied_on_the_rig():
    env = gym.make(PEND, params=FREE, realism=Realism(latency=0.0001), reference="step_fixed").unwrapped
    env.reset(seed=0, options={"initial_state": np.zeros(2)})
    env.set_latency(0.025)
    env.step(np.array([10.0]))  # due 25 ms later ...
    env.set_latency(0.0)
    env.step(np.array([-10.0]))  # ... overtaken by this one, due 0.1 ms after it was sent
    for _ in range(3):
        env.step(np.array([-10.0]))
    assert env._rig.W[0, 1] == -10.0 and env.queued_inputs == 0  # the held command; nothing waits


def test_rig_preset_values_are_what_the_plants_record():
    assert dataclasses.asdict(rigs.resolve("harsh", nmpc_gym.envs.arm.TwoLinkArmEnv.PLANT)) == dataclasses.asdict(
        ARM_RIG.harsh
    )


def test_the_environments_page_lists_every_realism_field():
    """docs/envs.md's field table is ``realism.field_table()`` (regenerate it from there when a field changes)."""
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()
    start = "<!-- realism fields: generated by nmpc_gym.realism.field_table() -->\n"
    block = page.split(start, 1)[1].split("\n<!-- end of the realism fields -->", 1)[0]
    assert block == "\n".join(rigs.field_table())
    assert all(f"`{name}`" in block for name in rigs.FIELDS)


BAD_VALUES = {"NaN": float("nan"), "inf": float("inf"), "negative": -1.0, "a string": "x", "three joints": (0.1,) * 3,
              "None": None}  # fmt: skip


@pytest.mark.parametrize("field", rigs.FIELDS)
def test_every_realism_field_refuses_bad_values_at_construction(field):
    """Each field of the conditions spec through NaN, inf, a negative, a string, the wrong length and None: a
    ValueError or TypeError when the env is made, never an env (a list of one value per joint is valid input)."""
    for name, value in BAD_VALUES.items():
        with pytest.raises((ValueError, TypeError)):
            gym.make(ARM, realism=Realism(**{field: value}))
            pytest.fail(f"realism.{field} = {name} was accepted")


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"latency": 1e9}, "at most the episode's duration = 6.0 s"),
        ({"realism": Realism(latency=1e9)}, "at most the episode's duration"),
        ({"latency": 5.0, "realism": Realism(latency=2.0)}, r"5.0 \+ 2.0 = 7.0 s"),
        ({"realism": Realism(sensor_delay=10**9)}, "fewer samples than the episode's 600"),
    ],
)
def test_a_latency_or_sensor_delay_beyond_the_episode_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ARM, **kw)


def test_set_latency_beyond_the_episode_is_refused_and_changes_nothing():
    env = gym.make(PEND, latency=0.01).unwrapped
    with pytest.raises(ValueError, match="at most the episode's duration"):
        env.set_latency(1e9)
    assert env.latency == 0.01 and gym.make(PEND, latency=6.0).unwrapped.latency == 6.0  # the bound itself is valid

"""The task's declared sensing (``nmpc_gym.task.Sensing``, ``task.sensing``) and the actuator's dead-zone inverse."""

import gymnasium as gym
import numpy as np
import pytest

import agents
import nmpc_gym  # noqa: F401  (registers the envs)
from agents.base import dead_zone_inverse
from nmpc_gym.realism import Realism
from nmpc_gym.task import EXACT, Sensing

ARM, ARM_RIG = "nmpc_gym/TwoLinkArm-v0", "nmpc_gym/TwoLinkArmRig-v0"
PEND, PEND_RIG = "nmpc_gym/InvertedPendulum-v0", "nmpc_gym/InvertedPendulumRig-v0"


@pytest.mark.parametrize("env_id", [ARM, PEND, "nmpc_gym/VanDerPol-v1"])
def test_the_ideal_ids_declare_exact_sensing(env_id):
    sensing = gym.make(env_id).unwrapped.task.sensing
    assert sensing == EXACT and sensing.exact and sensing.delay(0.01) == 0.0
    assert sensing.describe() == "exact"


def test_a_rig_family_declares_its_lab_rig_never_the_draw():
    """The arm's rig id declares the lab rig (4096 counts, difference velocities at 10 Hz, 3 ms); the episode's
    draw (in ``info["realism"]``) differs and does not change the declaration."""
    env = gym.make(ARM_RIG)
    declared = env.unwrapped.task.sensing
    assert declared.position_quantum == pytest.approx((2 * np.pi / 4096,) * 2)
    assert (declared.velocity, declared.velocity_cutoff, declared.sensor_delay) == ("difference", 10.0, 0)
    assert declared.latency == pytest.approx(3e-3) and not declared.exact
    draws = []
    for seed in (0, 1):
        _, info = env.reset(seed=seed)
        draws.append(info["realism"]["encoder_counts"])
        assert env.unwrapped.task.sensing == declared
    assert draws[0] != draws[1] and 4096 not in draws
    pend = gym.make(PEND_RIG).unwrapped.task.sensing
    assert pend.position_quantum == pytest.approx((2 * np.pi / 2048,)) and pend.latency == pytest.approx(0.01)


def test_keywords_and_a_users_rig_declare_theirs():
    env = gym.make(ARM, realism=Realism(encoder_counts=1024, sensor_delay=1), latency=0.004)
    s = env.unwrapped.task.sensing
    assert s.position_quantum == pytest.approx((2 * np.pi / 1024,) * 2) and s.velocity == "true"
    assert s.delay(0.01) == pytest.approx(0.014)
    assert s.position_variances([0, 1]) == pytest.approx([(2 * np.pi / 1024) ** 2 / 12] * 2)
    noisy = gym.make(PEND, measurement_noise=[0.01, 0.1]).unwrapped.task.sensing
    assert noisy.noise == (0.01, 0.1) and noisy.position_variances([0]) == pytest.approx([1e-4])
    assert "noise" in noisy.describe()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"velocity": "kalman"}, r"sensing.velocity must be one of \['true', 'difference'\], got 'kalman'"),
        ({"position_quantum": (-1.0,)}, "position_quantum takes finite numbers >= 0"),
        ({"latency": float("nan")}, "sensing.latency must be a finite number >= 0, got nan"),
        ({"sensor_delay": 1.5}, "sensor_delay must be an integer >= 0, got 1.5"),
    ],
)
def test_bad_sensing_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Sensing(**kwargs)


# -- the dead-zone inverse ---------------------------------------------------------------------------------------
def test_the_dead_zone_inverse_through_the_dead_zone_gives_the_torque():
    """Through a dead zone of half-width b (applied = u - b sign(u) outside the band), the inverse's command applies
    exactly the law's torque outside the ramp (|u| >= ramp x b), and stays within the limits."""
    band, u_max = np.array([2.0]), np.array([10.0])
    for u in (-8.0, -0.5, 0.5, 3.0, 7.9):
        cmd = dead_zone_inverse(np.array([u]), band, u_max)
        applied = np.sign(cmd) * np.maximum(np.abs(cmd) - band, 0.0)
        assert applied == pytest.approx([u])
    assert dead_zone_inverse(np.array([9.5]), band, u_max) == pytest.approx([10.0])
    assert dead_zone_inverse(np.array([0.0]), band, u_max) == pytest.approx([0.0])


def test_dead_zone_compensation_tracks_through_a_dead_zone():
    """PID on the arm with a 5 % dead zone (3 N m on joint 1) and nothing else: the inverse of the known band restores
    the ideal tracking. Measured nRMSE (3 s, seeds 0 and 1), ideal / dead zone / compensated: sine 0.5719 / 0.7715 /
    0.5725 and 0.2974 / 0.3732 / 0.2976; irregular 0.5714 / 0.7409 / 0.5714 and 0.8264 / 1.2645 / 0.8265. Asserted:
    compensated within 1 % of the ideal, the dead zone alone above 1.2x (the negative control). (The MPCs' own
    disturbance estimates absorb much of a dead zone on these paths, so PID shows the inverse alone.)"""
    from nmpc_gym.evaluation.episode import rollout
    from nmpc_gym.evaluation.metrics import episode_metrics

    for ref in ("sine", "irregular"):
        ideal = gym.make(ARM, reference=ref, duration=3.0)
        dz = gym.make(ARM, reference=ref, duration=3.0, realism=Realism(dead_zone=0.05))
        band = 0.05 * dz.unwrapped.task.u_max
        for seed in (0, 1):
            e0, e1, e2 = (
                episode_metrics(rollout(env, agents.make("pid", env, **kw), seed), False)["nrmse_worst"]
                for env, kw in ((ideal, {}), (dz, {}), (dz, {"dead_zone": band}))
            )
            assert e2 == pytest.approx(e0, rel=0.01) and e1 > 1.2 * e0, (ref, seed, e0, e1, e2)


@pytest.mark.parametrize(
    ("value", "message"),
    [(-1.0, "must be >= 0 and below the input limits"), ([1.0, 2.0, 3.0], "one number or 1"), (25.0, "below")],
)
def test_bad_dead_zones_are_refused(value, message):
    with pytest.raises(ValueError, match=message):
        agents.make("pid", gym.make(PEND), dead_zone=value)


# -- PID's derivative filter ------------------------------------------------------------------------------------
def test_pid_filters_its_derivative_only_on_estimated_velocities():
    """On exact sensing the default PID has no filter (its actions bit for bit those of ``derivative_cutoff=0``); on
    the pendulum's rig it filters at 5 Hz, which cuts the input's total variation the differenced velocities
    cause. Measured total variation (2 s of sine on rigs 0-2; no filter / 5 Hz): 59.5 / 30.0, 204.4 / 69.2,
    224.7 / 98.0 N m (0.50x, 0.34x, 0.44x). Asserted: the filter below 0.6x on every seed (the negative control:
    none)."""
    from nmpc_gym.evaluation.episode import rollout
    from nmpc_gym.evaluation.metrics import episode_metrics

    ideal = gym.make(PEND, reference="sine", duration=2.0)
    default = agents.make("pid", ideal)
    assert default.derivative_cutoff == 0.0
    a = rollout(ideal, default, 0).actions
    b = rollout(ideal, agents.make("pid", ideal, derivative_cutoff=0.0), 0).actions
    assert np.array_equal(a, b)
    rig = gym.make(PEND_RIG, reference="sine", duration=2.0)
    assert agents.make("pid", rig).derivative_cutoff == 5.0
    for seed in (0, 1, 2):
        tv = [
            episode_metrics(rollout(rig, agents.make("pid", rig, **kw), seed), False)["total_variation_0"]
            for kw in ({"derivative_cutoff": 0.0}, {})
        ]
        assert tv[1] < 0.6 * tv[0], (seed, tv)
    with pytest.raises(ValueError, match="derivative_cutoff must be >= 0, got -1"):
        agents.make("pid", rig, derivative_cutoff=-1)

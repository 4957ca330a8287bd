"""nmpc_gym.wrappers: each wrapper on Gymnasium's Pendulum-v1 (the env checker, and what it says it does), the
wrapper chains on nmpc_gym's ideal envs against the rig's in-kernel effects bit for bit (with negative controls),
bad arguments refused with the value."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym import realism as rigs
from nmpc_gym.realism import Realism
from nmpc_gym.wrappers import (
    ActionDelay,
    DeadZone,
    DifferenceVelocity,
    EncoderQuantization,
    MeasurementNoise,
    SensorDelay,
)

ROOT = Path(__file__).resolve().parents[1]
PEND, ARM, VDP = "nmpc_gym/InvertedPendulum-v0", "nmpc_gym/TwoLinkArm-v0", "nmpc_gym/VanDerPol-v1"
# (id, keywords, position entries, velocity entries); the arm on its compiled closed form, which the rig's step
# integrates (its default plant of truth, Pinocchio, agrees with it to about 1e-12, not bit for bit)
OURS = [
    (PEND, {}, [0], [1]),
    (ARM, {"dynamics": "compiled"}, [0, 1], [2, 3]),
    (VDP, {}, [0], [1]),
]
SENSING = {"encoder_counts": 4096, "velocity": "difference", "velocity_cutoff": 20.0, "sensor_delay": 2}
PENDULUM_DT = 0.05  # Pendulum-v1's control period [s]


# -- on Gymnasium's Pendulum-v1 -----------------------------------------------------------------------------------
def angle_and_speed(obs):
    """Pendulum-v1's observation (cos, sin, speed) as (angle in (-pi, pi] [rad], speed [rad/s])."""
    return np.array([np.arctan2(obs[1], obs[0]), obs[2]], dtype=np.float32)


def pendulum_angles():
    """Pendulum-v1 observed as its angle and speed (an env with a position entry)."""
    space = gym.spaces.Box(np.float32([-np.pi, -8.0]), np.float32([np.pi, 8.0]), dtype=np.float32)
    return gym.wrappers.TransformObservation(gym.make("Pendulum-v1"), angle_and_speed, space)


def checker_warnings(env):
    """The warnings of Gymnasium's env checker on ``env`` (render skipped: the wrappers do not render)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    return sorted({re.sub(r"\(.*\)", "", str(w.message)) for w in caught})  # the env's text removed


def checked(env, base=lambda: gym.make("Pendulum-v1")):
    """``env`` after Gymnasium's env checker, which passes and warns of nothing it does not warn of on the
    unwrapped ``base`` (Pendulum-v1's own: its action space is not normalised, it is wrapped by gym.make)."""
    assert checker_warnings(env) == checker_warnings(base())
    return env


def run(env, actions, seed=0):
    """Observations and infos of an episode of ``env`` under ``actions`` (the reset's first)."""
    obs, info = env.reset(seed=seed)
    observations, infos = [obs], [info]
    for u in actions:
        obs, _, term, trunc, info = env.step(u)
        observations.append(obs)
        infos.append(info)
        assert not (term or trunc)
    return np.array(observations), infos


def pendulum_actions(n, seed=1):
    return np.random.default_rng(seed).uniform(-2.0, 2.0, (n, 1)).astype(np.float32)


def test_encoder_quantization_puts_the_entries_on_the_encoders_levels():
    counts = 64
    q = 2 * np.pi / counts
    env = checked(EncoderQuantization(gym.make("Pendulum-v1"), [0, 1], counts))
    U = pendulum_actions(60)
    got, _ = run(env, U)
    raw, _ = run(gym.make("Pendulum-v1"), U)
    levels = got[:, :2].astype(np.float64) / q
    assert np.max(np.abs(levels - np.round(levels))) < 1e-4  # multiples of the quantum (float32 observations)
    err = np.abs(got[:, :2].astype(np.float64) - raw[:, :2])
    assert err.max() <= q / 2 + 1e-6 and err.max() > 0.3 * q  # within half a count, and not exact
    assert np.array_equal(got[:, 2], raw[:, 2])  # the other entry passes
    assert np.allclose(env.observation_space.high[:2], 1 + q / 2)  # the bounds widened by half a quantum


def test_difference_velocity_is_the_backward_difference_of_the_observed_angle():
    """Pendulum-v1 moves its angle by speed x dt each step, so away from the +-pi wrap the raw difference is the
    speed it observes (to float32 rounding), and the filtered one follows the same recursion as SciPy's filter."""
    env = checked(DifferenceVelocity(pendulum_angles(), [0], [1], dt=PENDULUM_DT), pendulum_angles)
    U = pendulum_actions(80)
    got, _ = run(env, U)
    raw, _ = run(pendulum_angles(), U)
    assert got[0, 1] == 0.0  # the first observation has no past
    step = np.diff(raw[:, 0].astype(np.float64))
    assert np.array_equal(got[1:, 1], (step / PENDULUM_DT).astype(np.float32))
    calm = np.abs(step) < np.pi  # not across the wrap
    assert calm.sum() > 60 and np.max(np.abs(got[1:, 1] - raw[1:, 1])[calm]) < 1e-3
    assert np.array_equal(got[:, 0], raw[:, 0])
    fc = 2.0
    low, _ = run(DifferenceVelocity(pendulum_angles(), [0], [1], dt=PENDULUM_DT, cutoff=fc), U)
    from scipy.signal import lfilter

    a = np.exp(-2 * np.pi * fc * PENDULUM_DT)
    expected = lfilter([1 - a], [1, -a], np.concatenate([[0.0], step / PENDULUM_DT]))
    assert np.max(np.abs(low[:, 1] - expected)) < 1e-4 * np.abs(expected).max()
    assert np.max(np.abs(low[:, 1] - got[:, 1])) > 1.0  # the filter is seen


@pytest.mark.parametrize("indices", [None, [2]])
def test_sensor_delay_shows_the_observation_of_samples_steps_earlier(indices):
    k = 3
    env = checked(SensorDelay(gym.make("Pendulum-v1"), k, indices=indices))
    U = pendulum_actions(40)
    got, _ = run(env, U)
    raw, _ = run(gym.make("Pendulum-v1"), U)
    idx = [0, 1, 2] if indices is None else indices
    still = [i for i in range(3) if i not in idx]
    past = np.concatenate([np.repeat(raw[:1], k, axis=0), raw[:-k]])  # the first observation until k have passed
    assert np.array_equal(got[:, idx], past[:, idx])
    assert np.array_equal(got[:, still], raw[:, still])
    assert not np.array_equal(got[:, idx], raw[:, idx])  # negative control: the delay is seen


def test_measurement_noise_is_gaussian_and_reproducible_with_the_reset_seed():
    std = np.array([0.0, 0.0, 0.05])
    env = checked(MeasurementNoise(gym.make("Pendulum-v1"), std))
    U = pendulum_actions(199)
    got, _ = run(env, U, seed=3)
    again, _ = run(env, U, seed=3)
    other, _ = run(env, U, seed=4)
    raw, _ = run(gym.make("Pendulum-v1"), U, seed=3)
    assert np.array_equal(got, again) and not np.array_equal(got[:, 2], other[:, 2])
    assert np.array_equal(got[:, :2], raw[:, :2])  # std 0: no noise
    inside = np.abs(raw[:, 2]) < 7.8  # away from the clipping at the speed's bound (8 rad/s)
    noise = (got[:, 2] - raw[:, 2])[inside]
    assert abs(noise.std() / 0.05 - 1) < 0.15 and abs(noise.mean()) < 0.02
    assert np.all(np.abs(got[:, 2]) <= 8.0)  # clipped into the observation space
    # the wrapper's own generator leaves the env's untouched
    plain = gym.make("Pendulum-v1")
    plain.reset(seed=3)
    env.reset(seed=3)
    assert env.unwrapped.np_random.bit_generator.state == plain.unwrapped.np_random.bit_generator.state


def test_action_delay_applies_the_action_given_steps_earlier():
    k = 2
    env = checked(ActionDelay(gym.make("Pendulum-v1"), k))
    U = pendulum_actions(50)
    got, _ = run(env, U)
    shifted = np.concatenate([np.zeros((k, 1), np.float32), U[:-k]])  # zeros before the first arrives
    expected, _ = run(gym.make("Pendulum-v1"), shifted)
    assert np.array_equal(got, expected)
    undelayed, _ = run(gym.make("Pendulum-v1"), U)
    assert not np.array_equal(got, undelayed)  # negative control


def test_dead_zone_zeroes_small_commands_and_shifts_the_others():
    band = 0.25  # of the bound 2 N m: +-0.5 N m
    env = checked(DeadZone(gym.make("Pendulum-v1"), band))
    f = env.action
    assert f(np.array([0.4], np.float32))[0] == 0.0 and f(np.array([-0.5], np.float32))[0] == 0.0
    assert np.isclose(f(np.array([1.5], np.float32))[0], 1.0) and np.isclose(f(np.array([-0.75], np.float32))[0], -0.25)
    assert f(np.array([7.0], np.float32))[0] == 1.5  # clipped to the bound first, then shifted
    U = pendulum_actions(50)
    got, _ = run(env, U)
    expected, _ = run(gym.make("Pendulum-v1"), [f(u) for u in U])
    assert np.array_equal(got, expected)


# -- against the rig's in-kernel effects, bit for bit -------------------------------------------------------------
def sensing_chain(env, pos, vel, nx, noise=0.0, skip=None):
    """The rig's sensing order as wrappers: noise, encoder on the positions, difference velocities, the delay of the
    state entries (``skip``: leave that wrapper out, the negative control)."""
    if noise and skip != "noise":
        env = MeasurementNoise(env, noise, indices=range(nx), rng="env")
    if skip != "encoder":
        env = EncoderQuantization(env, pos, SENSING["encoder_counts"])
    if skip != "velocity":
        env = DifferenceVelocity(env, pos, vel, dt=env.unwrapped.dt, cutoff=SENSING["velocity_cutoff"])
    if skip != "delay":
        env = SensorDelay(env, SENSING["sensor_delay"], indices=range(nx))
    return env


def trajectory(env, steps=200, seed=7):
    """An episode of one of our envs reset with ``seed`` under fixed actions (uniform in +-1.2 of the bound: some
    saturate, some fall in a dead zone): (observations, true states) as arrays."""
    U = np.random.default_rng(1).uniform(-1.2, 1.2, (steps, env.action_space.shape[0])) * env.action_space.high
    obs, infos = run(env, U, seed=seed)
    return obs, np.array([i["state"] for i in infos])


def paired(a, b, steps=200):
    """The trajectories of two envs with the same seed and actions."""
    return trajectory(a, steps), trajectory(b, steps)


@pytest.mark.parametrize("noise", [0.0, 0.01])
@pytest.mark.parametrize("env_id, kw, pos, vel", OURS, ids=[o[0] for o in OURS])
def test_the_sensing_chain_is_the_rigs_sensing_bit_for_bit(env_id, kw, pos, vel, noise):
    rig = gym.make(env_id, realism=Realism(**SENSING), measurement_noise=noise, **kw)
    ideal = gym.make(env_id, **kw)
    nx = ideal.unwrapped.task.nx
    (a, xa), (b, xb) = paired(rig, sensing_chain(ideal, pos, vel, nx, noise))
    assert np.array_equal(xa, xb)  # the same plant
    assert np.array_equal(a[:, :nx], b[:, :nx])  # the measured state, bit for bit
    assert np.array_equal(a, b)  # and the reference preview after it (not delayed)


@pytest.mark.parametrize("skip", ["noise", "encoder", "velocity", "delay"])
def test_the_chain_without_one_wrapper_is_not_the_rig(skip):
    """Negative control: each wrapper of the chain is needed for the equality above."""
    rig = gym.make(PEND, realism=Realism(**SENSING), measurement_noise=0.01)
    (a, _), (b, _) = paired(rig, sensing_chain(gym.make(PEND), [0], [1], 2, 0.01, skip=skip), steps=50)
    assert not np.array_equal(a[:, :2], b[:, :2])


def test_measurement_noise_from_the_env_generator_is_the_envs_measurement_noise():
    std = [0.02, 0.3]
    (a, xa), (b, xb) = paired(
        gym.make(PEND, measurement_noise=std), MeasurementNoise(gym.make(PEND), std, range(2), "env")
    )
    assert np.array_equal(a, b) and np.array_equal(xa, xb)
    c, _ = trajectory(MeasurementNoise(gym.make(PEND), std, range(2)))  # the wrapper's own stream
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("env_id, kw", [(PEND, {}), (ARM, {"dynamics": "compiled"})], ids=[PEND, ARM])
def test_dead_zone_is_the_rigs_dead_zone_on_the_state_trajectory(env_id, kw):
    """The rig's stage cost is of the commanded action, the wrapped env's of the dead-zoned one: the states and
    observations agree, the rewards need not."""
    band = 0.15
    (a, xa), (b, xb) = paired(
        gym.make(env_id, realism=Realism(dead_zone=band), **kw), DeadZone(gym.make(env_id, **kw), band)
    )
    assert np.array_equal(xa, xb) and np.array_equal(a, b)
    _, xc = trajectory(gym.make(env_id, **kw))  # negative control: no dead zone
    assert not np.array_equal(xa, xc)


@pytest.mark.parametrize("steps", [1, 3])
@pytest.mark.parametrize("env_id, kw", [(PEND, {}), (ARM, {}), (VDP, {})], ids=[PEND, ARM, VDP])
def test_action_delay_is_the_latency_keyword_of_whole_periods(env_id, kw, steps):
    dt = gym.make(env_id).unwrapped.dt
    (a, xa), (b, xb) = paired(gym.make(env_id, latency=steps * dt, **kw), ActionDelay(gym.make(env_id, **kw), steps))
    assert np.array_equal(xa, xb) and np.array_equal(a, b)
    _, xc = trajectory(ActionDelay(gym.make(env_id, **kw), steps - 1))  # negative control: one period less
    assert not np.array_equal(xa, xc)


def test_action_delay_against_the_rigs_latency_within_rounding():
    """The rig schedules a command on its clock of accumulated periods: a latency of one period is due at
    (t0 + dt) - t0, which rounds to within 1e-17 s of the period's end, so the rig may integrate the period as
    dt - eps plus a step of eps. The states then agree to rounding (measured 3e-14 rad over 300 steps), not bit
    for bit; the env keyword (above) counts whole integration sub-steps and is exact."""
    (a, xa), (b, xb) = paired(gym.make(PEND, realism=Realism(latency=0.01)), ActionDelay(gym.make(PEND), 1), steps=300)
    assert np.max(np.abs(xa - xb)) < 1e-11
    _, xc = trajectory(gym.make(PEND), steps=300)  # negative control: no delay
    assert np.max(np.abs(xa - xc)) > 1e-3


# -- arguments ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make, message",
    [
        (lambda e: EncoderQuantization(e, [5], 64), r"indices must be distinct integers in 0 \.\. 2, got \[5\]"),
        (lambda e: EncoderQuantization(e, [0, 0], 64), r"no repeats\), got \[0, 0\]"),
        (lambda e: EncoderQuantization(e, 0, 64), r"sequence of distinct integers .* got 0"),
        (lambda e: EncoderQuantization(e, [0], 0), r"counts must be > 0, got \[0.0\]"),
        (
            lambda e: EncoderQuantization(e, [0, 1], [64, 32, 16]),
            r"counts must be a number or have shape \(2,\), got shape \(3,\)",
        ),
        (lambda e: DifferenceVelocity(e, [0], [1, 2], 0.05), r"one velocity entry per position .* \[0\] .* \[1, 2\]"),
        (lambda e: DifferenceVelocity(e, [0], [0], 0.05), r"entries \[0\] are both positions and velocities"),
        (lambda e: DifferenceVelocity(e, [0], [2], -0.05), r"dt \[s\] must be > 0, got -0.05"),
        (lambda e: DifferenceVelocity(e, [0], [2], 0.05, cutoff=10.0), r"\[0, 10.0\) Hz for dt = 0.05 s.*got 10.0"),
        (lambda e: DifferenceVelocity(e, [0], [2], 0.05, cutoff=-1), r"cutoff \[Hz\] must be >= 0, got -1"),
        (lambda e: SensorDelay(e, -1), r"samples must be an integer >= 0, got -1"),
        (lambda e: SensorDelay(e, 1.5), r"samples must be an integer, got 1.5"),
        (lambda e: SensorDelay(e, 1, indices=[3]), r"0 \.\. 2 or None \(all entries\), got \[3\]"),
        (lambda e: MeasurementNoise(e, -0.1), r"std must be >= 0, got \[-0.1, -0.1, -0.1\]"),
        (lambda e: MeasurementNoise(e, 0.1, rng="global"), r"rng must be one of \['wrapper', 'env'\], got 'global'"),
        (lambda e: ActionDelay(e, -2), r"steps must be an integer >= 0, got -2"),
        (lambda e: DeadZone(e, 1.0), r"fraction of the action bound in \[0, 1\), got 1.0"),
        (lambda e: DeadZone(e, "0.1"), r"band \[fraction of u_max\] must be a finite real number, got '0.1'"),
    ],
)
def test_bad_arguments_are_refused_with_the_value(make, message):
    with pytest.raises(ValueError, match=message):
        make(gym.make("Pendulum-v1"))


def test_spaces_the_wrappers_cannot_take_are_refused():
    with pytest.raises(ValueError, match=r"SensorDelay needs a 1-D Box observation space, got Discrete\(16\)"):
        SensorDelay(gym.make("FrozenLake-v1"), 1)
    with pytest.raises(ValueError, match=r"ActionDelay needs a 1-D Box action space, got Discrete\(4\)"):
        ActionDelay(gym.make("FrozenLake-v1"), 1)
    unbounded = gym.Wrapper(gym.make("Pendulum-v1"))
    unbounded.action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    with pytest.raises(ValueError, match=r"DeadZone needs finite action bounds"):
        DeadZone(unbounded, 0.1)
    with pytest.raises(ValueError, match=r"DeadZone takes finite real actions of shape \(1,\).*nan"):
        DeadZone(gym.make("Pendulum-v1"), 0.1).action(np.array([np.nan]))


def test_the_wrappers_page_snippet_runs():
    """docs/wrappers.md's example, verbatim."""
    text = (ROOT / "docs" / "wrappers.md").read_text()
    (snippet,) = [b for b in re.findall(r"^```python\n(.*?)^```", text, flags=re.M | re.S) if "Pendulum-v1" in b]
    namespace: dict = {}
    exec(compile(snippet, "docs/wrappers.md", "exec"), namespace)
    assert namespace["obs"].shape == (2,)


def test_the_realism_kernels_are_the_ones_the_wrappers_call():
    """The wrappers reuse the rig's kernels rather than copies of their arithmetic."""
    import nmpc_gym.wrappers as w

    assert w.quantise is rigs.quantise and w.dead_zone is rigs.dead_zone and w.low_pass_factor is rigs.low_pass_factor

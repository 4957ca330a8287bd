import numpy as np
import pytest

import gymnasium as gym

import nmpc_gym  # noqa: F401
from nmpc_gym.references import BASE_REFERENCES, FAMILIES, ReferenceProfile, build_reference, irregular

PROFILE = ReferenceProfile(operating_point=(0.1,), amplitude=(0.5,), start=(0.0,), step_size=(0.4,))
T = 0.01 * np.arange(700)


def rng(seed=0):
    return np.random.default_rng(seed)


def test_irregular_formula():
    t = np.array([0.0, 0.5, 1.7, 3.3])
    expected = 0.1 + 0.5 * (
        0.6 * np.sin(2 * np.pi * 0.3 * t)
        + 0.3 * np.sin(2 * np.pi * 0.9 * t + 1)
        + 0.1 * np.sign(np.sin(2 * np.pi * 0.2 * t))
    )
    np.testing.assert_allclose(build_reference("irregular_fixed", t, PROFILE, rng())[:, 0], expected)
    assert irregular(np.zeros(1))[0] == pytest.approx(0.3 * np.sin(1.0))


def test_step_and_sine():
    r = build_reference("step_fixed", T, PROFILE, rng())[:, 0]
    assert np.all(r[T < 0.2] == 0.0) and np.all(r[T >= 0.2] == pytest.approx(0.4))
    s = build_reference("sine_fixed", T, PROFILE, rng())[:, 0]
    np.testing.assert_allclose(s, 0.1 + 0.5 * np.sin(2 * np.pi * 0.5 * T))


@pytest.mark.parametrize("name", FAMILIES)
def test_families_are_seeded_and_varied(name):
    """A seed picks a member: same seed, same reference; 20 seeds, 20 different references."""
    a = build_reference(name, T, PROFILE, rng(3))
    np.testing.assert_array_equal(a, build_reference(name, T, PROFILE, rng(3)))
    members = {build_reference(name, T, PROFILE, rng(s)).tobytes() for s in range(20)}
    assert len(members) == 20


def test_family_ranges():
    """Members follow the documented ranges and stay in the envelope of the fixed member."""
    for s in range(200):
        step = build_reference("step", T, PROFILE, rng(s))[:, 0]
        jump = np.nonzero(np.diff(step))[0]
        assert len(jump) == 1 and 0.2 <= T[jump[0] + 1] <= 1.0 + 0.01 and step[0] == 0.0
        assert 0.5 * 0.4 - 1e-12 <= abs(step[-1]) <= 0.4 + 1e-12
        sine = build_reference("sine", T, PROFILE, rng(s))[:, 0]
        assert np.all(np.abs(sine - 0.1) <= 0.5 + 1e-12) and np.ptp(sine) > 0.9  # full amplitude over 7 s
        irr = build_reference("irregular", T, PROFILE, rng(s))[:, 0]
        assert np.all(np.abs(irr - 0.1) <= 0.5 + 1e-12)
    signs = {np.sign(build_reference("step", T, PROFILE, rng(s))[-1, 0]) for s in range(20)}
    assert signs == {-1.0, 1.0}


def test_the_sine_family_has_a_frequency_band_and_random_phase():
    t = 0.001 * np.arange(20000)  # 20 s
    freqs, phases = [], []
    for s in range(50):
        r = build_reference("sine", t, PROFILE, rng(s))[:, 0] - 0.1
        spectrum = np.abs(np.fft.rfft(r))
        freqs.append(np.fft.rfftfreq(len(t), 0.001)[np.argmax(spectrum)])
        phases.append(np.arcsin(np.clip(r[0] / 0.5, -1, 1)))
    assert 0.25 - 0.05 <= min(freqs) < 0.3 and 0.45 < max(freqs) <= 0.5 + 0.05  # 0.5 Hz x U(0.5, 1.0)
    assert np.ptp(phases) > 2.5


@pytest.mark.parametrize("env_id", ["nmpc_gym/InvertedPendulum-v0", "nmpc_gym/VanDerPol-v1", "nmpc_gym/TwoLinkArm-v0"])
def test_families_in_the_env_follow_the_seed(env_id):
    env = gym.make(env_id, reference="irregular", duration=1.0)
    refs = [env.unwrapped._ref.copy() for s in (0, 0, 1) if env.reset(seed=s)]
    np.testing.assert_array_equal(refs[0], refs[1])
    assert not np.array_equal(refs[0], refs[2])
    fixed = gym.make(env_id, reference="irregular_fixed", duration=1.0)
    for s in (0, 1):
        fixed.reset(seed=s)
        ref = fixed.unwrapped._ref.copy()
    fixed.reset(seed=0)
    np.testing.assert_array_equal(ref, fixed.unwrapped._ref)  # the fixed member ignores the seed
    for name in ("step", "sine", "irregular"):  # no member leaves the output limits (reset would raise)
        env = gym.make(env_id, reference=name, duration=1.0)
        for s in range(100):
            env.reset(seed=s)


def test_random_is_seeded_bounded_and_varied():
    a = build_reference("random", T, PROFILE, rng(1))
    np.testing.assert_array_equal(a, build_reference("random", T, PROFILE, rng(1)))
    assert not np.array_equal(a, build_reference("random", T, PROFILE, rng(2)))
    assert np.all(np.abs(a - 0.1) <= 0.5 + 1e-12)
    # several held levels and smooth segments; measured (seed 1, 7 s): 233 distinct values, 6 levels held
    # >= 0.2 s (the 6 segments that start within 7 s), 231 samples on half-cosine ramps, 1 jump (> 0.05 per
    # sample; the ramps' largest step is 0.012). Thresholds: > 200 values, >= 5 levels, >= 150 ramp samples, >= 1 jump
    r = a[:, 0]
    assert len(np.unique(np.round(r, 9))) > 200
    change = np.flatnonzero(np.diff(r) != 0) + 1
    held = np.diff(np.concatenate([[0], change, [len(r)]]))  # lengths of the runs of equal samples
    assert np.sum(held >= 20) >= 5, held
    step = np.abs(np.diff(r))
    assert np.sum((step > 0) & (step <= 0.05)) >= 150 and np.sum(step > 0.05) >= 1, step[step > 0]
    assert np.all(np.isfinite(a))


def test_callable_and_array_references():
    r = build_reference(lambda t: np.array([2 * t]), T[:5], PROFILE, rng())
    np.testing.assert_allclose(r[:, 0], 2 * T[:5])
    arr = build_reference(np.array([1.0, 2.0]), T[:4], PROFILE, rng())
    np.testing.assert_array_equal(arr[:, 0], [1.0, 2.0, 2.0, 2.0])  # holds the last sample


@pytest.mark.parametrize(
    "bad,match",
    [
        ("circle", "unknown reference 'circle'"),
        (np.ones((3, 2)), r"shape \(n, 1\)"),
        (lambda t: np.array([np.nan]), "non-finite"),
        (lambda t: np.ones(2), "1 value"),
    ],
)
def test_bad_references(bad, match):
    with pytest.raises(ValueError, match=match):
        build_reference(bad, T[:3], PROFILE, rng())


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        build_reference("nope", T, PROFILE, rng(), paths={"circle": lambda t: t[:, None]})
    for name in (*BASE_REFERENCES, "circle"):
        assert name in str(err.value)


def test_chirp_sweeps_from_f0_to_three_times_the_sine_frequency():
    from nmpc_gym.references import CHIRP_END, CHIRP_START, CHIRP_TIME

    t = 0.001 * np.arange(8000)
    r = build_reference("chirp", t, PROFILE, rng())[:, 0] - 0.1
    assert np.all(np.abs(r) <= 0.5 + 1e-12)
    crossings = t[1:][np.diff(np.sign(r)) != 0]
    freq = 0.5 / np.diff(crossings)  # half a period between zero crossings
    mid = 0.5 * (crossings[1:] + crossings[:-1])
    expected = CHIRP_START + (CHIRP_END * 0.5 - CHIRP_START) * np.minimum(mid, CHIRP_TIME) / CHIRP_TIME
    np.testing.assert_allclose(freq[mid > 1.0], expected[mid > 1.0], rtol=0.05)
    assert freq[-1] == pytest.approx(1.5, rel=0.02)  # held at f1 after T


def _numpy_random_steps_and_segments(t, centre, half_range, rng, segment=(0.5, 2.0)):
    """The numpy implementation the compiled table replaced (the independent reference of the next test)."""
    T = float(t[-1]) if len(t) else 0.0
    starts, levels, smooth = [0.0], [rng.uniform(-1.0, 1.0, len(centre))], [False]
    while starts[-1] <= T:
        starts.append(starts[-1] + rng.uniform(*segment))
        levels.append(rng.uniform(-1.0, 1.0, len(centre)))
        smooth.append(bool(rng.integers(2)))
    starts_a, levels_a = np.array(starts), np.array(levels)
    k = np.searchsorted(starts_a, t, side="right") - 1
    seg_len = starts_a[k + 1] - starts_a[k]
    w = np.clip((t - starts_a[k]) / (0.5 * seg_len), 0.0, 1.0)
    w = np.where(np.array(smooth)[k], 0.5 - 0.5 * np.cos(np.pi * w), 1.0)
    prev = levels_a[np.maximum(k - 1, 0)]
    unit = prev + w[:, None] * (levels_a[k] - prev)
    return centre + half_range * unit


def test_compiled_random_family_equals_the_numpy_version_bit_for_bit():
    from nmpc_gym.references import random_steps_and_segments

    for ny, dt in ((1, 0.01), (2, 0.01), (2, 0.003)):
        t = dt * np.arange(int(6.5 / dt))
        centre, half = np.linspace(-0.5, 0.5, ny), np.linspace(0.5, 1.0, ny)
        for seed in range(300):
            a = random_steps_and_segments(t, centre, half, np.random.default_rng(seed))
            b = _numpy_random_steps_and_segments(t, centre, half, np.random.default_rng(seed))
            assert np.array_equal(a, b), (ny, dt, seed)


def test_the_sign_of_sin_where_certain_equals_numpy():
    """The irregular family's square wave without a sin where its sign is certain (the batch's tables): equal to
    np.sign(np.sin(x)) on random arguments and next to every multiple of pi, where NumPy's sin decides."""
    from nmpc_gym.references import _sign_of_sin_where_certain

    k = np.arange(8) * np.pi
    edges = np.concatenate([k, np.nextafter(k, np.inf), np.nextafter(k, -np.inf), k + 1e-12, k + 2e-9, k - 2e-9])
    for x in (np.random.default_rng(0).uniform(0.0, 20.0, (7, 3000, 2)), edges[edges >= 0], np.array([-1.0, 2e6])):
        sign, near = _sign_of_sin_where_certain(x)
        sign[near] = np.sign(np.sin(x[near]))
        assert np.array_equal(sign, np.sign(np.sin(x)))
    assert near.all() and not _sign_of_sin_where_certain(np.array([1.0, 4.0]))[1].any()

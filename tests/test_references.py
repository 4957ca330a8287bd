import numpy as np
import pytest

from nmpc_gym.references import BASE_REFERENCES, ReferenceProfile, build_reference, irregular

PROFILE = ReferenceProfile(operating_point=(0.1,), amplitude=(0.5,), start=(0.0,), step_size=(0.4,))
T = 0.01 * np.arange(700)


def rng(seed=0):
    return np.random.default_rng(seed)


def test_irregular_formula():
    t = np.array([0.0, 0.5, 1.7, 3.3])
    expected = 0.1 + 0.5 * (0.6 * np.sin(2 * np.pi * 0.3 * t) + 0.3 * np.sin(2 * np.pi * 0.9 * t + 1)
                            + 0.1 * np.sign(np.sin(2 * np.pi * 0.2 * t)))
    np.testing.assert_allclose(build_reference("irregular", t, PROFILE, rng())[:, 0], expected)
    assert irregular(np.zeros(1))[0] == pytest.approx(0.3 * np.sin(1.0))


def test_step_and_sine():
    r = build_reference("step", T, PROFILE, rng())[:, 0]
    assert np.all(r[T < 0.2] == 0.0) and np.all(r[T >= 0.2] == pytest.approx(0.4))
    s = build_reference("sine", T, PROFILE, rng())[:, 0]
    np.testing.assert_allclose(s, 0.1 + 0.5 * np.sin(2 * np.pi * 0.5 * T))


def test_random_is_seeded_bounded_and_varied():
    a = build_reference("random", T, PROFILE, rng(1))
    np.testing.assert_array_equal(a, build_reference("random", T, PROFILE, rng(1)))
    assert not np.array_equal(a, build_reference("random", T, PROFILE, rng(2)))
    assert np.all(np.abs(a - 0.1) <= 0.5 + 1e-12)
    assert len(np.unique(np.round(a, 9))) > 5  # several levels and smooth segments
    assert np.all(np.isfinite(a))


def test_callable_and_array_references():
    r = build_reference(lambda t: np.array([2 * t]), T[:5], PROFILE, rng())
    np.testing.assert_allclose(r[:, 0], 2 * T[:5])
    arr = build_reference(np.array([1.0, 2.0]), T[:4], PROFILE, rng())
    np.testing.assert_array_equal(arr[:, 0], [1.0, 2.0, 2.0, 2.0])  # holds the last sample


@pytest.mark.parametrize("bad,match", [
    ("circle", "unknown reference 'circle'"), (np.ones((3, 2)), r"shape \(n, 1\)"),
    (lambda t: np.array([np.nan]), "non-finite"), (lambda t: np.ones(2), "1 value"),
])
def test_bad_references(bad, match):
    with pytest.raises(ValueError, match=match):
        build_reference(bad, T[:3], PROFILE, rng())


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        build_reference("nope", T, PROFILE, rng(), paths={"circle": lambda t: t[:, None]})
    for name in (*BASE_REFERENCES, "circle"):
        assert name in str(err.value)

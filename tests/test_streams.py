"""nmpc_gym.streams: NumPy's default generator on arrays, compiled: every function against NumPy itself, bit for
bit (seeding through SeedSequence, PCG64's outputs, the 32-bit buffer and each distribution the resets use)."""

import numpy as np
import pytest
from gymnasium.utils import seeding

from nmpc_gym import streams

SEEDS = [0, 1, 5, 123, 2**31, 2**32 - 1, 2**32, 2**40 + 7, 2**63 - 1, 2**64 + 3, 2**130 + 11, 10**40]


def test_seeding_equals_default_rng_and_gymnasium():
    S = streams.seeded(SEEDS)
    for k, s in enumerate(SEEDS):
        assert np.array_equal(S[k], streams.state_of(np.random.default_rng(s))), s
        assert np.array_equal(S[k], streams.state_of(seeding.np_random(s)[0])), s
    small = streams.seeded([3, 4])  # the vectorised path (seeds < 2^63) and the per-seed one give the same
    assert np.array_equal(small, streams.seeded([3, 4, 2**70])[:2])
    fresh = streams.seeded([None, None])  # fresh entropy: two different generators
    assert not np.array_equal(fresh[0], fresh[1])
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        streams.seeded([-(2**70)])


@pytest.mark.parametrize("seed", [0, 7, 2**45 + 1])
def test_draws_equal_numpy_bit_for_bit(seed):
    """Interleaved draws of every kind from one row and one Generator: the same values and the same end state
    (the interleaving exercises the 32-bit buffer of ``next_uint32`` between 64-bit draws)."""
    S, g = streams.seeded([seed]), np.random.default_rng(seed)
    ours, theirs = [], []
    for _ in range(3000):
        ours += [streams.random(S, 0), streams.uniform(S, 0, 0.2, 1.0), float(streams.bounded(S, 0, 1))]
        theirs += [g.random(), g.uniform(0.2, 1.0), float(g.integers(0, 2))]
        ours += [streams.standard_normal(S, 0), float(streams.bounded(S, 0, 6)), float(streams.next_uint32(S, 0))]
        theirs += [g.standard_normal(), float(g.integers(0, 7)), float(g.integers(0, 2**32, dtype=np.uint32))]
        ours += [float(streams.next_uint64(S, 0)), float(streams.bounded(S, 0, 2**31 + 5))]
        theirs += [float(g.integers(0, 2**64, dtype=np.uint64)), float(g.integers(0, 2**31 + 6))]
    assert np.array_equal(np.array(ours), np.array(theirs))
    assert np.array_equal(S[0], streams.state_of(g))


def test_standard_normal_tails_equal_numpy():
    """Enough normals that the ziggurat's slow paths (its wedges and the tail beyond r) run, and match."""
    S, g = streams.seeded([11]), np.random.default_rng(11)
    ours = np.array([streams.standard_normal(S, 0) for _ in range(200_000)])
    theirs = g.standard_normal(200_000)
    assert np.abs(theirs).max() > 3.6541528853610088  # the tail (idx 0, beyond r) was drawn
    assert np.array_equal(ours, theirs)


def test_generator_and_state_of_round_trip():
    S = streams.seeded([9])
    streams.next_uint32(S, 0)  # a buffered half pending
    g = streams.generator(S[0])
    assert np.array_equal(streams.state_of(g), S[0])
    assert g.integers(0, 2**32, dtype=np.uint32) == streams.next_uint32(S, 0)  # the buffer moved with the state
    assert g.random() == streams.random(S, 0)
    with pytest.raises(ValueError, match="only PCG64"):
        streams.state_of(np.random.Generator(np.random.MT19937(0)))

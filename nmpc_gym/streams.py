"""NumPy's default generator (``np.random.default_rng(seed)``: PCG64 seeded through a SeedSequence) on arrays,
compiled, for the batched env's resets: one row of ``uint64`` per generator instead of a Python object.

A row is ``(state high, state low, increment high, increment low, has_uint32, uinteger)``: the 128-bit PCG64
state and increment and the buffered half of a 64-bit draw that NumPy's ``next_uint32`` keeps. The compiled
functions below reproduce NumPy's algorithms on it (its SeedSequence hash, PCG64's XSL-RR output, and the
distributions of ``numpy/random/src/distributions``), so a row seeded with ``s`` gives the stream of
``np.random.default_rng(s)`` (and of Gymnasium's ``seeding.np_random(s)``), draw for draw and bit for bit
(tests/test_streams.py checks every function against NumPy). ``generator(row)`` and ``state_of(generator)``
convert between the two.

Numba's own support for passing a ``np.random.Generator`` into a compiled function gives the same streams, but
unboxes the generator at every call (about 50 us per call here): per env and per reset that is the whole
budget, which is why the batch keeps its generators as rows.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence

import numpy as np
from numba import njit
from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r

ROW = 6  # words per generator row
U1, U8, U11, U16, U31, U32, U58, U63, U64 = (np.uint64(k) for k in (1, 8, 11, 16, 31, 32, 58, 63, 64))
M32 = np.uint64(0xFFFFFFFF)
M52 = np.uint64(0x000FFFFFFFFFFFFF)
LOW8 = np.uint64(0xFF)
MULT_HI, MULT_LO = np.uint64(2549297995355413924), np.uint64(4865540595714422341)  # PCG's 128-bit multiplier
INIT_A, MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)  # SeedSequence's hash constants
INIT_B, MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
MIX_L, MIX_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
POOL = 4  # SeedSequence's pool size (uint32 words)
TO_DOUBLE = 1.0 / 9007199254740992.0  # 2^-53
KI, WI, FI = ki_double.astype(np.uint64), wi_double.astype(np.float64), fi_double.astype(np.float64)


@njit(cache=True)
def _mul64(a, b):
    """(high, low) words of the 128-bit product of two uint64."""
    a0, a1, b0, b1 = a & M32, a >> U32, b & M32, b >> U32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> U32) + (p01 & M32) + (p10 & M32)
    return p11 + (p01 >> U32) + (p10 >> U32) + (mid >> U32), a * b


@njit(cache=True)
def _advance(S, i):
    """PCG64's step: state = state * multiplier + increment (mod 2^128)."""
    hi, lo = _mul64(S[i, 1], MULT_LO)
    hi += S[i, 1] * MULT_HI + S[i, 0] * MULT_LO
    lo2 = lo + S[i, 3]
    S[i, 0] = hi + S[i, 2] + (U1 if lo2 < lo else np.uint64(0))
    S[i, 1] = lo2


@njit(cache=True)
def next_uint64(S, i):
    """The next 64-bit output of row i (PCG64's XSL-RR)."""
    _advance(S, i)
    x = S[i, 0] ^ S[i, 1]
    rot = S[i, 0] >> U58
    return (x >> rot) | (x << ((U64 - rot) & U63))


@njit(cache=True)
def next_uint32(S, i):
    """NumPy's PCG64 ``next_uint32``: the low half of a 64-bit draw, its high half kept for the next call."""
    if S[i, 4] != 0:
        S[i, 4] = 0
        return S[i, 5]
    v = next_uint64(S, i)
    S[i, 4], S[i, 5] = U1, v >> U32
    return v & M32


@njit(cache=True)
def random(S, i):
    """``Generator.random()``: a double in [0, 1) from the top 53 bits of a draw."""
    return float(next_uint64(S, i) >> U11) * TO_DOUBLE


@njit(cache=True)
def uniform(S, i, low, high):
    """``Generator.uniform(low, high)``: low + (high - low) * random()."""
    return low + (high - low) * random(S, i)


@njit(cache=True)
def bounded(S, i, rng):
    """``Generator.integers(0, rng + 1)`` for 0 < rng < 2^32 - 1: Lemire's method on 32-bit draws, as NumPy's
    ``buffered_bounded_lemire_uint32``."""
    rng_excl = np.uint64(rng) + U1
    m = next_uint32(S, i) * rng_excl
    leftover = m & M32
    if leftover < rng_excl:
        threshold = (M32 - np.uint64(rng)) % rng_excl
        while leftover < threshold:
            m = next_uint32(S, i) * rng_excl
            leftover = m & M32
    return np.int64(m >> U32)


@njit(cache=True)
def standard_normal(S, i):
    """``Generator.standard_normal()``: NumPy's ziggurat (``random_standard_normal``) with its tables."""
    while True:
        r = next_uint64(S, i)
        idx = np.int64(r & LOW8)
        r >>= U8
        rabs = (r >> U1) & M52
        x = float(rabs) * WI[idx]
        if r & U1:
            x = -x
        if rabs < KI[idx]:
            return x
        if idx == 0:
            while True:
                xx = -ziggurat_nor_inv_r * np.log1p(-random(S, i))
                yy = -np.log1p(-random(S, i))
                if yy + yy > xx * xx:
                    return -(ziggurat_nor_r + xx) if (rabs >> U8) & U1 else ziggurat_nor_r + xx
        elif (FI[idx - 1] - FI[idx]) * random(S, i) + FI[idx] < np.exp(-0.5 * x * x):
            return x


@njit(cache=True)
def _hashmix(value, hc):
    value ^= hc[0]
    hc[0] = (hc[0] * MULT_A) & M32
    value = (value * hc[0]) & M32
    return value ^ (value >> U16)


@njit(cache=True)
def _mix(x, y):
    r = (MIX_L * x - MIX_R * y) & M32
    return r ^ (r >> U16)


@njit(cache=True)
def seed_row(S, i, words, n_words):
    """Row i := ``np.random.default_rng(SeedSequence(entropy))`` where ``words[:n_words]`` are the entropy's
    uint32 words, least significant first (SeedSequence's ``mix_entropy`` and ``generate_state(4, uint64)``,
    then PCG64's ``srandom``)."""
    hc = np.array([INIT_A])
    pool = np.empty(POOL, dtype=np.uint64)
    for k in range(POOL):
        pool[k] = _hashmix(np.uint64(words[k]) if k < n_words else np.uint64(0), hc)
    for src in range(POOL):
        for dst in range(POOL):
            if src != dst:
                pool[dst] = _mix(pool[dst], _hashmix(pool[src], hc))
    for src in range(POOL, n_words):
        for dst in range(POOL):
            pool[dst] = _mix(pool[dst], _hashmix(np.uint64(words[src]), hc))
    out = np.empty(8, dtype=np.uint64)
    h = INIT_B
    for k in range(8):
        v = pool[k % POOL] ^ h
        h = (h * MULT_B) & M32
        v = (v * h) & M32
        out[k] = v ^ (v >> U16)
    seed_hi, seed_lo = out[0] | (out[1] << U32), out[2] | (out[3] << U32)
    inc_hi, inc_lo = out[4] | (out[5] << U32), out[6] | (out[7] << U32)
    S[i, 0], S[i, 1] = np.uint64(0), np.uint64(0)
    S[i, 2], S[i, 3] = (inc_hi << U1) | (inc_lo >> U63), (inc_lo << U1) | U1
    _advance(S, i)
    lo = S[i, 1] + seed_lo
    S[i, 0] += seed_hi + (U1 if lo < S[i, 1] else np.uint64(0))
    S[i, 1] = lo
    _advance(S, i)
    S[i, 4], S[i, 5] = np.uint64(0), np.uint64(0)


def entropy_words(seeds: Sequence[int | None]) -> tuple[np.ndarray, np.ndarray]:
    """(words, counts): each seed's uint32 words, least significant first, as SeedSequence coerces an integer
    (0 is one word 0); None draws fresh entropy, 128 bits from the OS, as ``SeedSequence()`` does."""
    ints = [secrets.randbits(32 * POOL) if s is None else int(s) for s in seeds]
    if ints and min(ints) >= 0 and max(ints) < 2**63:
        v = np.array(ints, dtype=np.uint64)
        words = np.stack([v & np.uint64(0xFFFFFFFF), v >> np.uint64(32)], axis=1)
        return words, np.where(v >> np.uint64(32) != 0, 2, 1).astype(np.int64)
    lists = [_words(s) for s in ints]
    words = np.zeros((len(ints), max((len(w) for w in lists), default=1)), dtype=np.uint64)
    for k, w in enumerate(lists):
        words[k, : len(w)] = w
    return words, np.array([len(w) for w in lists], dtype=np.int64)


def _words(s: int) -> list[int]:
    if s < 0:
        raise ValueError(f"a seed must be an integer >= 0, got {s}")
    out = []
    while True:
        out.append(s & 0xFFFFFFFF)
        s >>= 32
        if not s:
            return out


def seeded(seeds: Sequence[int | None]) -> np.ndarray:
    """Rows (len(seeds), ROW) of the generators ``np.random.default_rng(s)`` for each seed (None: fresh entropy)."""
    words, counts = entropy_words(seeds)
    S = np.zeros((len(seeds), ROW), dtype=np.uint64)
    _seed_rows(S, np.arange(len(seeds)), words, counts)
    return S


@njit(cache=True)
def _seed_rows(S, rows, words, counts):
    for k in range(rows.shape[0]):
        seed_row(S, rows[k], words[k], counts[k])


def generator(row: np.ndarray) -> np.random.Generator:
    """A ``np.random.Generator`` (PCG64) in the state of ``row`` (a copy: drawing from it leaves the row as is)."""
    g = np.random.Generator(np.random.PCG64())
    hi, lo, inc_hi, inc_lo, has, half = (int(v) for v in row)
    g.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": (hi << 64) | lo, "inc": (inc_hi << 64) | inc_lo},
        "has_uint32": has,
        "uinteger": half,
    }
    return g


def state_of(g: np.random.Generator) -> np.ndarray:
    """The row of a PCG64 generator's current state (the inverse of ``generator``)."""
    st = g.bit_generator.state
    if st["bit_generator"] != "PCG64":
        raise ValueError(f"only PCG64 generators have a row, got a {st['bit_generator']}")
    s, inc, mask = st["state"]["state"], st["state"]["inc"], (1 << 64) - 1
    return np.array([s >> 64, s & mask, inc >> 64, inc & mask, st["has_uint32"], st["uinteger"]], dtype=np.uint64)

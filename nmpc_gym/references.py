"""Reference trajectories for the tracking tasks.

A reference is given by name, by a callable ``r(t) -> array (ny,)`` or as an array of samples
(one row per control period, ``(n, ny)`` or ``(n,)`` for one output). Named references are shaped by a
plant's ``ReferenceProfile`` (operating point, amplitude, step size).

"step", "sine", "irregular" and "random" are seeded *families*: every episode draws its member from
the generator the environment passes (its ``np_random``), so a seed picks a reference and the same seed
gives the same one. "step_fixed", "sine_fixed" and "irregular_fixed" are single fixed trajectories
(the family's reference member, used by regression data and by studies that need one signal):

- step: from ``start`` to ``start + s * step_size`` per output, s = +-U(STEP_LEVEL) with a random sign,
  at a time U(STEP_TIME); step_fixed: s = +1 at ``step_time``.
- sine: ``operating_point + amplitude sin(2 pi f t + phi)``, f = U(SINE_FREQUENCY) x ``sine_frequency``,
  phi = U(0, 2 pi) per output; sine_fixed: f = ``sine_frequency``, phi = 0.
- irregular: ``amplitude (a1 0.6 sin(2 pi 0.3 t + p1) + a2 0.3 sin(2 pi 0.9 t + p2) + a3 0.1 sign(sin(2 pi
  0.2 t + p3)))`` with factors a = U(IRREGULAR_WEIGHT) and phases p = U(0, 2 pi) per output;
  irregular_fixed: a = 1, p = (0, 1, 0).
- random: random levels held for random durations (``random_steps_and_segments``).
- chirp (fixed): ``operating_point + amplitude sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)))``, a linear sweep
  from f0 = CHIRP_START Hz to f1 = CHIRP_END x ``sine_frequency`` over T = CHIRP_TIME seconds, held at f1
  after T: a frequency-response test that the RL training mixture leaves out.

Family members stay within +-amplitude of the operating point (steps: within +-step_size of the start,
in either direction), and a sine member is never faster than the fixed one, so families do not ask for
more input than their fixed members (a 0.75 Hz sine of amplitude 1 would need |u| ~ 22 on Van der Pol,
whose limit is 10).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from nmpc_gym import streams

FAMILIES = ("step", "sine", "irregular", "random")
FIXED = ("step_fixed", "sine_fixed", "irregular_fixed", "chirp")
BASE_REFERENCES = FAMILIES + FIXED
STEP_LEVEL = (0.5, 1.0)  # |step| / step_size
STEP_TIME = (0.2, 1.0)  # [s]
SINE_FREQUENCY = (0.5, 1.0)  # x the profile's sine_frequency (never faster: the fixed 0.5 Hz sine already
# needs |u| ~ (2 pi 0.5)^2 = 9.9 of Van der Pol's 10)
IRREGULAR_WEIGHT = (0.7, 1.0)  # factor on each component's amplitude
CHIRP_START, CHIRP_END, CHIRP_TIME = 0.1, 3.0, 6.0  # [Hz], [x sine_frequency], [s]
STEPS = ("step", "step_fixed")  # the references whose step response (overshoot, rise, settling) is measured
IRREGULAR_COMPONENTS = ((0.6, 0.3), (0.3, 0.9), (0.1, 0.2))  # (amplitude, frequency [Hz]); the last is a square wave

ReferenceSpec = str | Mapping[str, float] | Callable[[float], np.ndarray] | np.ndarray
# the compiled draws (``draw_member``): a family by its code; TABLE is a reference tabulated once (no draws)
FAMILY_CODES = {name: code for code, name in enumerate(FAMILIES)}
TABLE = len(FAMILIES)
SIN_FAMILIES = ("sine", "irregular")  # tabulated by NumPy from the compiled draws (``tabulate_members``)
TABLE_CHUNK = 256  # members tabulated per NumPy pass (bounds its temporaries)


@dataclass(frozen=True)
class ReferenceProfile:
    """Shape of the named references of one plant (all arrays have one entry per output).

    Attributes:
        operating_point: output value the references are centred on.
        amplitude: amplitude A of "sine" and "irregular", and the half-range of "random".
        start: output before the "step" (the nominal initial output).
        step_size: size of the "step".
        step_time: time of the "step" [s].
        sine_frequency: frequency of "sine" [Hz].
    """

    operating_point: tuple[float, ...]
    amplitude: tuple[float, ...]
    start: tuple[float, ...]
    step_size: tuple[float, ...]
    step_time: float = 0.2
    sine_frequency: float = 0.5


def irregular(
    t: np.ndarray,
    weights: tuple[float, float, float] = (1.0, 1.0, 1.0),
    phases: tuple[float, float, float] = (0.0, 1.0, 0.0),
) -> np.ndarray:
    """The unit 'irregular' signal, by default 0.6 sin(2 pi 0.3 t) + 0.3 sin(2 pi 0.9 t + 1)
    + 0.1 sign(sin(2 pi 0.2 t)); ``weights`` scale and ``phases`` shift the three terms."""
    (a1, f1), (a2, f2), (a3, f3) = IRREGULAR_COMPONENTS
    return (
        weights[0] * a1 * np.sin(2 * np.pi * f1 * t + phases[0])
        + weights[1] * a2 * np.sin(2 * np.pi * f2 * t + phases[1])
        + weights[2] * a3 * np.sign(np.sin(2 * np.pi * f3 * t + phases[2]))
    )


def _family(name: str, t: np.ndarray, profile: ReferenceProfile, rng: np.random.Generator) -> np.ndarray:
    """One member of the "step", "sine" or "irregular" family (see the module docstring), (len(t), ny)."""
    op, amp = np.array(profile.operating_point, float), np.array(profile.amplitude, float)
    ny = len(op)
    if name == "step":
        level = np.add(
            profile.start,
            rng.choice((-1.0, 1.0), ny) * rng.uniform(*STEP_LEVEL, ny) * np.array(profile.step_size, float),
        )
        return np.where((t >= rng.uniform(*STEP_TIME))[:, None], level, np.array(profile.start, float))
    if name == "sine":
        f = profile.sine_frequency * rng.uniform(*SINE_FREQUENCY, ny)
        return op + amp * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0.0, 2 * np.pi, ny))
    weights, phases = rng.uniform(*IRREGULAR_WEIGHT, (ny, 3)), rng.uniform(0.0, 2 * np.pi, (ny, 3))
    return op + amp * np.stack([irregular(t, weights[i], phases[i]) for i in range(ny)], axis=1)


def random_steps_and_segments(
    t: np.ndarray,
    centre: np.ndarray,
    half_range: np.ndarray,
    rng: np.random.Generator,
    segment: tuple[float, float] = (0.5, 2.0),
) -> np.ndarray:
    """Random levels held for random durations, entered either by a jump or a smooth cosine ramp.

    Each segment lasts U(segment) seconds; its level is U(centre - half_range, centre + half_range)
    per output, and with probability 1/2 the level is reached by a half-cosine over the segment's
    first half instead of a jump.
    """
    t = np.asarray(t, float)
    starts, levels, smooth = _random_segments(
        rng, float(t[-1]) if len(t) else 0.0, len(centre), float(segment[0]), float(segment[1])
    )
    return _hold_and_ramp(t, starts, levels, smooth, np.asarray(centre, float), np.asarray(half_range, float))


@njit(cache=True)
def _random_segments(rng, T, ny, low, high):
    """The draws of ``random_steps_and_segments``, compiled, from the same generator in the same order (numba's
    Generator methods are NumPy's algorithms on the generator's own state: the streams are equal, tested):
    the first level, then per segment its duration U(low, high), its level U(-1, 1) per output and whether it
    is entered smoothly (an integer in {0, 1}), until the segments pass T."""
    n, cap = 1, 16
    starts, levels, smooth = np.zeros(cap), np.zeros((cap, ny)), np.zeros(cap, dtype=np.bool_)
    levels[0] = rng.uniform(-1.0, 1.0, ny)
    while starts[n - 1] <= T:
        if n == cap:  # grow
            cap *= 2
            s2, l2, m2 = np.zeros(cap), np.zeros((cap, ny)), np.zeros(cap, dtype=np.bool_)
            s2[:n], l2[:n], m2[:n] = starts[:n], levels[:n], smooth[:n]
            starts, levels, smooth = s2, l2, m2
        starts[n] = starts[n - 1] + rng.uniform(low, high)
        levels[n] = rng.uniform(-1.0, 1.0, ny)
        smooth[n] = rng.integers(0, 2) != 0
        n += 1
    return starts[:n], levels[:n], smooth[:n]


@njit(cache=True)
def _hold_and_ramp(t, starts, levels, smooth, centre, half_range):
    """The table of ``random_steps_and_segments`` from its draws, compiled (a reset's largest cost otherwise):
    at time t in segment k (starts[k] <= t < starts[k + 1]) the level moves from segment k - 1's to segment
    k's by the weight w = clip((t - starts[k]) / (half the segment), 0, 1), eased by a half-cosine where
    ``smooth[k]``, else 1 (a jump). The arithmetic of the numpy version it replaced, in its order (equal bit for
    bit, tests/test_references.py; the ramp's cos is skipped where w = 1, cos(pi) = -1 exactly)."""
    n, ny = t.shape[0], levels.shape[1]
    out = np.empty((n, ny))
    k = 0
    for i in range(n):
        ti = t[i]
        while starts[k + 1] <= ti:  # the last start lies beyond the last time
            k += 1
        w = min(max((ti - starts[k]) / (0.5 * (starts[k + 1] - starts[k])), 0.0), 1.0)
        if smooth[k] and w < 1.0:  # at w = 1 the ramp is done: 0.5 - 0.5 cos(pi) is exactly 1 (not computed)
            w = 0.5 - 0.5 * np.cos(np.pi * w)
        else:
            w = 1.0
        kp = max(k - 1, 0)
        for j in range(ny):
            prev = levels[kp, j]
            out[i, j] = centre[j] + half_range[j] * (prev + w * (levels[k, j] - prev))
    return out


@njit(cache=True)
def draw_member(S, i, code, t, op, amp, start, step_size, sine_frequency, out, drawn):
    """The draws of one family member from generator row ``i`` of ``S`` (``nmpc_gym.streams``), compiled, in the
    order and with the algorithms of ``_family`` / ``random_steps_and_segments`` on a ``np.random.Generator``
    (equal bit for bit, tests/test_vector.py). "step" and "random" are tabulated here into ``out`` (the flat
    table, row-major (len(t), ny)); "sine" and "irregular" leave their draws in ``drawn`` for
    ``tabulate_members`` (their tables need NumPy's sin): the scaled frequencies then the phases (sine, ny each),
    the weights then the phases (irregular, (ny, 3) each, row-major)."""
    ny, n = op.shape[0], t.shape[0]
    if code == 0:  # step: choice((-1, 1), ny) (integers(0, 2) per output), then U(STEP_LEVEL) per output, then the time
        sign = np.empty(ny)
        for j in range(ny):
            sign[j] = 1.0 if streams.bounded(S, i, 1) == 1 else -1.0
        level = np.empty(ny)
        for j in range(ny):
            level[j] = start[j] + sign[j] * streams.uniform(S, i, STEP_LEVEL[0], STEP_LEVEL[1]) * step_size[j]
        at = streams.uniform(S, i, STEP_TIME[0], STEP_TIME[1])
        for k in range(n):
            for j in range(ny):
                out[k * ny + j] = level[j] if t[k] >= at else start[j]
    elif code == 1:
        for j in range(ny):
            drawn[j] = sine_frequency * streams.uniform(S, i, SINE_FREQUENCY[0], SINE_FREQUENCY[1])
        for j in range(ny):
            drawn[ny + j] = streams.uniform(S, i, 0.0, 2 * np.pi)
    elif code == 2:
        for k in range(3 * ny):
            drawn[k] = streams.uniform(S, i, IRREGULAR_WEIGHT[0], IRREGULAR_WEIGHT[1])
        for k in range(3 * ny):
            drawn[3 * ny + k] = streams.uniform(S, i, 0.0, 2 * np.pi)
    else:
        starts, levels, smooth = _random_segments_row(S, i, t[n - 1] if n else 0.0, ny, 0.5, 2.0)
        out[:] = _hold_and_ramp(t, starts, levels, smooth, op, amp).reshape(-1)


@njit(cache=True)
def _random_segments_row(S, i, T, ny, low, high):
    """``_random_segments`` on generator row ``i`` of ``S`` instead of a ``np.random.Generator``."""
    n, cap = 1, 16
    starts, levels, smooth = np.zeros(cap), np.zeros((cap, ny)), np.zeros(cap, dtype=np.bool_)
    for j in range(ny):
        levels[0, j] = streams.uniform(S, i, -1.0, 1.0)
    while starts[n - 1] <= T:
        if n == cap:  # grow
            cap *= 2
            s2, l2, m2 = np.zeros(cap), np.zeros((cap, ny)), np.zeros(cap, dtype=np.bool_)
            s2[:n], l2[:n], m2[:n] = starts[:n], levels[:n], smooth[:n]
            starts, levels, smooth = s2, l2, m2
        starts[n] = starts[n - 1] + streams.uniform(S, i, low, high)
        for j in range(ny):
            levels[n, j] = streams.uniform(S, i, -1.0, 1.0)
        smooth[n] = streams.bounded(S, i, 1) != 0
        n += 1
    return starts[:n], levels[:n], smooth[:n]


def tabulate_members(name: str, t: np.ndarray, profile: ReferenceProfile, drawn: np.ndarray) -> np.ndarray:
    """The tables (m, len(t) * ny) of m "sine" or "irregular" members from their compiled draws (``draw_member``),
    with the arithmetic of ``_family`` in its order, equal bit for bit: the sin arguments and the sums are
    compiled (IEEE arithmetic, the same operations), the sines are NumPy's own ``np.sin`` (whose results a
    compiled sin need not match), TABLE_CHUNK members at a time."""
    op, amp = np.array(profile.operating_point, float), np.array(profile.amplitude, float)
    ny, m, n = len(op), drawn.shape[0], len(t)
    if name not in SIN_FAMILIES:
        raise ValueError(f"tabulate_members tabulates {list(SIN_FAMILIES)}, got {name!r}")
    out = np.empty((m, n * ny))
    (a1, f1), (a2, f2), (a3, f3) = IRREGULAR_COMPONENTS
    for a in range(0, m, TABLE_CHUNK):
        d = np.ascontiguousarray(drawn[a : a + TABLE_CHUNK])
        if name == "sine":
            x = _sine_arguments(d, t, ny)
            np.sin(x, out=x)
            out[a : a + len(d)] = _scale(x, op, amp).reshape(len(d), -1)
            continue
        x = _irregular_arguments(d, t, ny, 2 * np.pi * f1, 2 * np.pi * f2, 2 * np.pi * f3)
        np.sin(x[0], out=x[0])
        np.sin(x[1], out=x[1])
        sign, near = _sign_of_sin_where_certain(x[2])
        if np.count_nonzero(near):
            sign[near] = np.sign(np.sin(x[2][near]))
        out[a : a + len(d)] = _irregular_sum(x[0], x[1], sign, d, op, amp, a1, a2, a3).reshape(len(d), -1)
    return out


@njit(cache=True)
def _sine_arguments(d, t, ny):
    """x[k, i, j] = (2 pi f[k, j]) t[i] + phi[k, j], as ``_family`` computes them."""
    x = np.empty((d.shape[0], t.shape[0], ny))
    for k in range(d.shape[0]):
        for j in range(ny):
            c = 2 * np.pi * d[k, j]
            for i in range(t.shape[0]):
                x[k, i, j] = c * t[i] + d[k, ny + j]
    return x


@njit(cache=True)
def _scale(s, op, amp):
    """op + amp * s per output (the last axis)."""
    out = np.empty_like(s)
    for k in range(s.shape[0]):
        for i in range(s.shape[1]):
            for j in range(s.shape[2]):
                out[k, i, j] = op[j] + amp[j] * s[k, i, j]
    return out


@njit(cache=True)
def _irregular_arguments(d, t, ny, c1, c2, c3):
    """The three sin arguments of ``irregular`` per member, time and output: (2 pi f_c t[i]) + phase[k, j, c]."""
    x = np.empty((3, d.shape[0], t.shape[0], ny))
    for k in range(d.shape[0]):
        for i in range(t.shape[0]):
            g1, g2, g3 = c1 * t[i], c2 * t[i], c3 * t[i]
            for j in range(ny):
                p = 3 * ny + 3 * j
                x[0, k, i, j] = g1 + d[k, p]
                x[1, k, i, j] = g2 + d[k, p + 1]
                x[2, k, i, j] = g3 + d[k, p + 2]
    return x


@njit(cache=True)
def _irregular_sum(s1, s2, sign, d, op, amp, a1, a2, a3):
    """op + amp ((w1 a1) s1 + (w2 a2) s2 + (w3 a3) sign), in ``irregular``'s order."""
    out = np.empty_like(s1)
    ny = s1.shape[2]
    for k in range(s1.shape[0]):
        for i in range(s1.shape[1]):
            for j in range(ny):
                w = 3 * j
                v = d[k, w] * a1 * s1[k, i, j] + d[k, w + 1] * a2 * s2[k, i, j]
                out[k, i, j] = op[j] + amp[j] * (v + d[k, w + 2] * a3 * sign[k, i, j])
    return out


PI_HI, PI_LO = 3.141592653589793, 1.2246467991473532e-16  # pi = PI_HI + PI_LO to about 1e-32
SIGN_GUARD = 1e-9  # closer than this to a multiple of pi, the sign of sin(x) is left to np.sin


@njit(cache=True)
def _sign_of_sin_where_certain(x):
    """(sign, near): ``np.sign(np.sin(x))`` without a sin where it is certain: x reduced by its multiple k of pi
    (Cody-Waite, pi in two parts) is +1 for even k and -1 for odd k; ``near`` marks the x within SIGN_GUARD of
    a multiple of pi (or outside [0, 1e6)), whose sign NumPy's sin must decide (its error is ~1e-16, not 1e-9)."""
    flat = x.reshape(-1)
    sign = np.empty(flat.shape[0])
    near = np.zeros(flat.shape[0], dtype=np.bool_)
    for q in range(flat.shape[0]):
        v = flat[q]
        if not (v >= 0.0 and v < 1e6):
            near[q] = True
            continue
        k = np.floor(v / PI_HI)
        r = (v - k * PI_HI) - k * PI_LO
        near[q] = abs(r) <= SIGN_GUARD or abs(r - PI_HI) <= SIGN_GUARD
        sign[q] = 1.0 if k % 2.0 == 0.0 else -1.0
    return sign.reshape(x.shape), near.reshape(x.shape)


def build_reference(
    reference: ReferenceSpec,
    t: np.ndarray,
    profile: ReferenceProfile,
    rng: np.random.Generator,
    paths: Mapping[str, Callable[[np.ndarray], np.ndarray]] | None = None,
) -> np.ndarray:
    """Sample a reference at times ``t``; returns a fresh float64 array (len(t), ny).

    Args:
        reference: a name (``BASE_REFERENCES`` or a key of ``paths``), a callable ``r(t)`` or samples.
            Arrays shorter than ``t`` hold their last sample.
        t: sample times [s].
        profile: the plant's reference shapes.
        rng: random generator for the families ("step", "sine", "irregular", "random").
        paths: extra named references of the plant, e.g. the arm's Cartesian paths.

    Raises:
        ValueError: for unknown names, wrong shapes or non-finite values.
    """
    paths = dict(paths or {})
    op = np.array(profile.operating_point, float)
    amp = np.array(profile.amplitude, float)
    ny = len(op)
    t = np.asarray(t, float)
    if isinstance(reference, str):
        if reference in ("step", "sine", "irregular"):
            r = _family(reference, t, profile, rng)
        elif reference == "step_fixed":
            r = np.where(
                (t >= profile.step_time)[:, None],
                np.add(profile.start, profile.step_size),
                np.array(profile.start, float),
            )
        elif reference == "sine_fixed":
            r = op + amp * np.sin(2 * np.pi * profile.sine_frequency * t)[:, None]
        elif reference == "irregular_fixed":
            r = op + amp * irregular(t)[:, None]
        elif reference == "chirp":
            f1, tc = CHIRP_END * profile.sine_frequency, np.minimum(t, CHIRP_TIME)
            phase = CHIRP_START * tc + (f1 - CHIRP_START) * tc**2 / (2 * CHIRP_TIME) + f1 * (t - tc)
            r = op + amp * np.sin(2 * np.pi * phase)[:, None]
        elif reference == "random":
            r = random_steps_and_segments(t, op, amp, rng)
        elif reference in paths:
            r = paths[reference](t)
        else:
            raise ValueError(
                f"unknown reference {reference!r}; valid names: {list(BASE_REFERENCES) + list(paths)}, "
                "or a callable r(t), or an array of samples"
            )
    elif callable(reference):
        r = np.array([np.asarray(reference(float(ti)), float).reshape(-1) for ti in t])
    else:
        arr = np.asarray(reference, float)
        if arr.ndim == 1 and ny == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != ny or arr.shape[0] == 0:
            raise ValueError(f"a reference array must have shape (n, {ny}) with n >= 1, got {arr.shape}")
        r = arr[np.minimum(np.arange(len(t)), len(arr) - 1)]
    r = np.array(r, dtype=np.float64).reshape(len(t), -1)
    if r.shape[1] != ny:
        raise ValueError(f"the reference must give {ny} value(s) per time, got {r.shape[1]}")
    if not np.all(np.isfinite(r)):
        raise ValueError("the reference contains non-finite values")
    return r

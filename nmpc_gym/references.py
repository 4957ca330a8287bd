"""Reference trajectories for the tracking tasks.

A reference is given by name, by a callable ``r(t) -> array (ny,)`` or as an array of samples
(one row per control period, ``(n, ny)`` or ``(n,)`` for one output). Named references are shaped by a
plant's ``ReferenceProfile`` (operating point, amplitude, step size); "random" draws from the
generator the environment passes (its ``np_random``), so it is reproducible from the env seed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

BASE_REFERENCES = ("step", "sine", "irregular", "random")

ReferenceSpec = str | Mapping[str, float] | Callable[[float], np.ndarray] | np.ndarray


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


def irregular(t: np.ndarray) -> np.ndarray:
    """The unit 'irregular' signal 0.6 sin(2 pi 0.3 t) + 0.3 sin(2 pi 0.9 t + 1) + 0.1 sign(sin(2 pi 0.2 t))."""
    return (0.6 * np.sin(2 * np.pi * 0.3 * t) + 0.3 * np.sin(2 * np.pi * 0.9 * t + 1.0)
            + 0.1 * np.sign(np.sin(2 * np.pi * 0.2 * t)))


def random_steps_and_segments(t: np.ndarray, centre: np.ndarray, half_range: np.ndarray,
                              rng: np.random.Generator, segment: tuple[float, float] = (0.5, 2.0)) -> np.ndarray:
    """Random levels held for random durations, entered either by a jump or a smooth cosine ramp.

    Each segment lasts U(segment) seconds; its level is U(centre - half_range, centre + half_range)
    per output, and with probability 1/2 the level is reached by a half-cosine over the segment's
    first half instead of a jump.
    """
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


def build_reference(reference: ReferenceSpec, t: np.ndarray, profile: ReferenceProfile,
                    rng: np.random.Generator,
                    paths: Mapping[str, Callable[[np.ndarray], np.ndarray]] | None = None) -> np.ndarray:
    """Sample a reference at times ``t``; returns a fresh float64 array (len(t), ny).

    Args:
        reference: a name (``BASE_REFERENCES`` or a key of ``paths``), a callable ``r(t)`` or samples.
            Arrays shorter than ``t`` hold their last sample.
        t: sample times [s].
        profile: the plant's reference shapes.
        rng: random generator for "random".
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
        if reference == "step":
            r = np.where((t >= profile.step_time)[:, None], np.add(profile.start, profile.step_size),
                         np.array(profile.start, float))
        elif reference == "sine":
            r = op + amp * np.sin(2 * np.pi * profile.sine_frequency * t)[:, None]
        elif reference == "irregular":
            r = op + amp * irregular(t)[:, None]
        elif reference == "random":
            r = random_steps_and_segments(t, op, amp, rng)
        elif reference in paths:
            r = paths[reference](t)
        else:
            raise ValueError(f"unknown reference {reference!r}; valid names: {list(BASE_REFERENCES) + list(paths)}, "
                             "or a callable r(t), or an array of samples")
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

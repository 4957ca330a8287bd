"""A lab rig's sensing and command effects as Gymnasium wrappers, for any env with 1-D ``Box`` spaces.

Each wrapper applies one effect of ``nmpc_gym.realism`` with that module's own kernels (``quantise``, ``dead_zone``,
``low_pass_factor``), so a chain in the rig's order reproduces the rig of nmpc_gym's envs bit for bit (the tests
pin it)::

    env = MeasurementNoise(env, std, indices=state, rng="env")  # the rig's noise (from the env's generator)
    env = EncoderQuantization(env, positions, counts)  # the encoder reads the noisy positions
    env = DifferenceVelocity(env, positions, velocities, dt, cutoff)  # velocities from the read positions
    env = SensorDelay(env, samples, indices=state)  # the whole measurement, samples steps old
    env = DeadZone(env, band)  # the command: dead zone ...
    env = ActionDelay(env, steps)  # ... and a latency of whole control periods

The observation wrappers act on the observation entries they are given (``indices``: positions into the flat
observation); the others pass unchanged. The effects that act *between* two control samples (a latency that is not
a whole number of periods, jitter, actuator lag, friction, a flexible joint) cannot be wrappers: a wrapper sees
only what ``step()`` takes and returns, once per period; nmpc_gym's envs apply them in their compiled step
(``realism=``).
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym import validation
from nmpc_gym.realism import dead_zone, low_pass_factor, quantise

NOISE_SOURCES = ("wrapper", "env")  # where MeasurementNoise draws its numbers
NOISE_STREAM = 0x6E6F697365  # mixed with the reset seed: the wrapper's noise stream differs from the env's own

__all__ = [
    "NOISE_SOURCES",
    "ActionDelay",
    "DeadZone",
    "DifferenceVelocity",
    "EncoderQuantization",
    "MeasurementNoise",
    "SensorDelay",
]

Obs = np.ndarray
Act = np.ndarray


def _box(wrapper: str, space: gym.Space[Any], what: str) -> gym.spaces.Box:
    """``space`` if it is a 1-D float ``Box``; else a ValueError naming the wrapper and the space."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1 or space.dtype is None:
        raise ValueError(f"{wrapper} needs a 1-D Box {what} space, got {space!r}")
    if space.dtype.kind != "f":
        raise ValueError(f"{wrapper} needs a float {what} space (its values change), got dtype {space.dtype}")
    return space


def _indices(name: str, value: Any, size: int, *, allow_none: bool = False) -> np.ndarray:
    """Distinct positions into a flat vector of ``size`` entries, as int64 (None: all of them, where allowed)."""
    valid = f"distinct integers in 0 .. {size - 1}" + (" or None (all entries)" if allow_none else "")
    if value is None and allow_none:
        return np.arange(size, dtype=np.int64)
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray, range)):
        raise ValueError(f"{name} must be a sequence of {valid}, got {value!r}")
    out = []
    for i in value:
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)) or not 0 <= i < size:
            raise ValueError(f"{name} must be {valid}, got {value!r} (bad entry {i!r})")
        out.append(int(i))
    if not out or len(set(out)) != len(out):
        raise ValueError(f"{name} must be {valid} (at least one, no repeats), got {value!r}")
    return np.array(out, dtype=np.int64)


def _copy(obs: Any) -> np.ndarray:
    """A fresh copy of an observation (a wrapper never hands out an array it keeps or was given)."""
    return np.array(obs, copy=True)


class EncoderQuantization(gym.ObservationWrapper[Obs, Act, Obs], gym.utils.RecordConstructorArgs):
    """Angles read by an incremental encoder: the observation entries ``indices`` rounded to the nearest multiple
    of the quantum 2 pi / counts [rad] (``nmpc_gym.realism.quantise``, the rig's ``encoder_counts``).

    The observation space of those entries is widened by half a quantum at each finite bound (a value near the
    bound can round past it).

    Args:
        env: the env; its observation space must be a 1-D float ``Box``.
        indices: the entries that are angles [rad], positions into the flat observation.
        counts: encoder counts per revolution (per 2 pi of the angle) [counts/rev], > 0; one for every entry or
            one per entry of ``indices``.
    """

    def __init__(self, env: gym.Env[Obs, Act], indices: Sequence[int], counts: float | Sequence[float]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, indices=indices, counts=counts)
        gym.ObservationWrapper.__init__(self, env)
        space = _box("EncoderQuantization", env.observation_space, "observation")
        self.indices = _indices("EncoderQuantization indices", indices, space.shape[0])
        self.counts = validation.vector("EncoderQuantization counts", counts, len(self.indices), positive=True)
        self.quanta = 2.0 * np.pi / self.counts  # [rad], the rig's expression
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        low[self.indices] -= 0.5 * self.quanta
        high[self.indices] += 0.5 * self.quanta
        self.observation_space = gym.spaces.Box(low.astype(space.dtype), high.astype(space.dtype), dtype=space.dtype)

    def observation(self, observation: Obs) -> Obs:
        out = _copy(observation)
        for i, q in zip(self.indices, self.quanta, strict=True):
            out[i] = quantise(float(out[i]), float(q))
        return out


class DifferenceVelocity(gym.ObservationWrapper[Obs, Act, Obs], gym.utils.RecordConstructorArgs):
    """Velocities estimated from the observed positions instead of measured: entry ``velocity_indices[j]`` becomes
    the backward difference (p_k - p_{k-1}) / dt [position unit / s] of entry ``position_indices[j]`` (as this
    observation shows it, e.g. already quantised), passed through a first-order low-pass
    v_k = a v_{k-1} + (1 - a) (p_k - p_{k-1}) / dt with a = exp(-2 pi cutoff dt) (``nmpc_gym.realism.low_pass_factor``;
    cutoff 0: the raw difference). The episode's first observation has no past: its estimate is 0, and the filter
    starts from it (the rig's ``velocity="difference"`` and ``velocity_cutoff``).

    The velocity entries' bounds become +-(high - low) / dt of their positions' bounds (what a difference of
    in-bound positions can reach; infinite for unbounded positions).

    Args:
        env: the env; its observation space must be a 1-D float ``Box``.
        position_indices: the position entries the velocities are estimated from.
        velocity_indices: the entries replaced by the estimates, one per position (disjoint from the positions).
        dt: the time between two observations (the env's control period) [s], > 0.
        cutoff: the low-pass filter's cutoff frequency [Hz], in [0, 1 / (2 dt)) (below Nyquist); 0: no filter.
    """

    def __init__(
        self,
        env: gym.Env[Obs, Act],
        position_indices: Sequence[int],
        velocity_indices: Sequence[int],
        dt: float,
        cutoff: float = 0.0,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, position_indices=position_indices, velocity_indices=velocity_indices, dt=dt, cutoff=cutoff
        )
        gym.ObservationWrapper.__init__(self, env)
        space = _box("DifferenceVelocity", env.observation_space, "observation")
        n = space.shape[0]
        self.position_indices = _indices("DifferenceVelocity position_indices", position_indices, n)
        self.velocity_indices = _indices("DifferenceVelocity velocity_indices", velocity_indices, n)
        if len(self.position_indices) != len(self.velocity_indices):
            raise ValueError(
                f"DifferenceVelocity takes one velocity entry per position entry, got positions "
                f"{list(position_indices)} and velocities {list(velocity_indices)}"
            )
        both = sorted(set(self.position_indices.tolist()) & set(self.velocity_indices.tolist()))
        if both:
            raise ValueError(f"DifferenceVelocity: entries {both} are both positions and velocities; they must differ")
        self.dt = validation.real("DifferenceVelocity dt [s]", dt, positive=True)
        self.cutoff = validation.real("DifferenceVelocity cutoff [Hz]", cutoff, nonneg=True)
        if not self.cutoff < 0.5 / self.dt:
            raise ValueError(
                f"DifferenceVelocity cutoff must be in [0, 1 / (2 dt)) = [0, {0.5 / self.dt}) Hz for dt = {self.dt} s "
                f"(below the Nyquist frequency), got {cutoff!r}"
            )
        self.alpha = float(low_pass_factor(self.cutoff, self.dt))
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        with np.errstate(invalid="ignore", over="ignore"):
            reach = (high[self.position_indices] - low[self.position_indices]) / self.dt
        reach = np.where(np.isfinite(reach), reach, np.inf)
        low[self.velocity_indices], high[self.velocity_indices] = -reach, reach
        self.observation_space = gym.spaces.Box(low.astype(space.dtype), high.astype(space.dtype), dtype=space.dtype)
        self._last = np.zeros(len(self.position_indices))  # the previous positions (float64)
        self._estimate = np.zeros(len(self.position_indices))  # the previous estimates (float64)
        self._first = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        self._first = True
        return super().reset(seed=seed, options=options)

    def observation(self, observation: Obs) -> Obs:
        out = _copy(observation)
        a, dt = self.alpha, self.dt
        for j, (p, v) in enumerate(zip(self.position_indices, self.velocity_indices, strict=True)):
            pj = float(out[p])
            if self._first:
                estimate = 0.0
            else:  # the rig's arithmetic, in its order
                estimate = a * self._estimate[j] + (1.0 - a) * ((pj - self._last[j]) / dt)
            self._estimate[j] = estimate
            self._last[j] = pj
            out[v] = estimate
        self._first = False
        return out


class SensorDelay(gym.ObservationWrapper[Obs, Act, Obs], gym.utils.RecordConstructorArgs):
    """A measurement that arrives late: the observation entries ``indices`` are those of the observation
    ``samples`` steps earlier; until the episode has that many, those of its first observation (the ring of the
    last samples + 1 observations is filled with the first at reset, as the rig's ``sensor_delay``).

    ``indices=None`` delays the whole observation. To delay only what is measured (nmpc_gym's envs: the state
    entries ``range(nx)``, not the reference preview that follows them) give those entries.

    Args:
        env: the env; its observation space must be a 1-D float ``Box``.
        samples: the delay [control steps], an integer >= 0 (0: no delay).
        indices: the delayed entries, positions into the flat observation; None: all.
    """

    def __init__(self, env: gym.Env[Obs, Act], samples: int, indices: Sequence[int] | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, samples=samples, indices=indices)
        gym.ObservationWrapper.__init__(self, env)
        space = _box("SensorDelay", env.observation_space, "observation")
        self.samples = validation.integer("SensorDelay samples", samples, minimum=0)
        self.indices = _indices("SensorDelay indices", indices, space.shape[0], allow_none=True)
        self._ring: collections.deque[np.ndarray] = collections.deque(maxlen=self.samples + 1)
        self._first = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        self._first = True
        return super().reset(seed=seed, options=options)

    def observation(self, observation: Obs) -> Obs:
        out = _copy(observation)
        if self._first:
            self._ring.clear()
            self._ring.extend(_copy(out) for _ in range(self.samples + 1))
            self._first = False
        else:
            self._ring.append(_copy(out))
        out[self.indices] = self._ring[0][self.indices]
        return out


class MeasurementNoise(gym.ObservationWrapper[Obs, Act, Obs], gym.utils.RecordConstructorArgs):
    """Gaussian sensor noise: the observation entries ``indices`` get ``std * z`` added, z standard normal, one
    draw per entry and observation (reset included), and are clipped into the observation space's bounds (as
    nmpc_gym's envs clip a noisy state to its limits).

    The numbers come from the wrapper's own generator (``rng="wrapper"``), seeded at every ``reset(seed=s)`` from
    s mixed with ``NOISE_STREAM`` (so it is reproducible with the reset seed, independent of the env's own draws,
    and leaves the env's generator untouched; a first reset without a seed seeds it from the OS), or from the
    env's ``np_random`` (``rng="env"``: one ``standard_normal(len(indices))`` after each reset and step, which is
    what nmpc_gym's envs draw for their ``measurement_noise``, so the wrapper on an ideal env reproduces it bit
    for bit; it moves the env's generator, so the env's later draws change).

    Args:
        env: the env; its observation space must be a 1-D float ``Box``.
        std: the noise's standard deviation [unit of each entry], >= 0; one for every entry or one per index.
        indices: the noisy entries, positions into the flat observation; None: all.
        rng: where the numbers come from, one of ``NOISE_SOURCES`` ("wrapper", "env").
    """

    def __init__(
        self,
        env: gym.Env[Obs, Act],
        std: float | Sequence[float],
        indices: Sequence[int] | None = None,
        rng: str = "wrapper",
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, std=std, indices=indices, rng=rng)
        gym.ObservationWrapper.__init__(self, env)
        space = _box("MeasurementNoise", env.observation_space, "observation")
        self.indices = _indices("MeasurementNoise indices", indices, space.shape[0], allow_none=True)
        self.std = validation.vector("MeasurementNoise std", std, len(self.indices), nonneg=True)
        self.source = validation.choice("MeasurementNoise rng", rng, NOISE_SOURCES)
        self._low = space.low.astype(np.float64)[self.indices]
        self._high = space.high.astype(np.float64)[self.indices]
        self._rng: np.random.Generator | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)  # the env validates the seed first
        if self.source == "wrapper" and (seed is not None or self._rng is None):
            self._rng = np.random.default_rng(None if seed is None else [int(seed), NOISE_STREAM])
        return self.observation(obs), info

    def observation(self, observation: Obs) -> Obs:
        out = _copy(observation)
        if self.source == "env":
            rng = self.env.np_random
        else:
            if self._rng is None:  # an observation before any reset (an env that allows it)
                self._rng = np.random.default_rng()
            rng = self._rng
        z = rng.standard_normal(len(self.indices))
        noisy = out[self.indices].astype(np.float64) + self.std * z
        out[self.indices] = np.clip(noisy, self._low, self._high)
        return out


class ActionDelay(gym.ActionWrapper[Obs, Act, Act], gym.utils.RecordConstructorArgs):
    """A latency of whole control periods: the action the env applies at step k is the one given at step
    k - ``steps``; before the first of them arrives, zeros (clipped into the action space if zero lies outside it).
    The same as nmpc_gym's env keyword ``latency = steps * dt`` or the rig's ``latency`` (bit for bit); a latency
    of a fraction of a period acts inside a period and needs the env's own keyword.

    Args:
        env: the env; its action space must be a 1-D ``Box``.
        steps: the delay [control steps], an integer >= 0 (0: none).
    """

    def __init__(self, env: gym.Env[Obs, Act], steps: int) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, steps=steps)
        gym.ActionWrapper.__init__(self, env)
        space = _box("ActionDelay", env.action_space, "action")
        self.steps = validation.integer("ActionDelay steps", steps, minimum=0)
        self._zero = np.clip(np.zeros(space.shape, dtype=space.dtype), space.low, space.high)
        self._queue: collections.deque[np.ndarray] = collections.deque()
        self._restart()

    def _restart(self) -> None:
        self._queue.clear()
        self._queue.extend(self._zero.copy() for _ in range(self.steps))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        self._restart()
        return super().reset(seed=seed, options=options)

    def action(self, action: Act) -> Act:
        if self.steps == 0:
            return action
        self._queue.append(np.array(action, copy=True))
        return self._queue.popleft()


class DeadZone(gym.ActionWrapper[Obs, Act, Act], gym.utils.RecordConstructorArgs):
    """An actuator that gives no torque for small commands: each action entry, first clipped into the action
    space's bounds (as a saturating amplifier, and as nmpc_gym's envs saturate before their dead zone), becomes 0
    inside +-band u_max and moves towards zero by band u_max outside, u - sign(u) band u_max (the continuous dead
    zone of ``nmpc_gym.realism.dead_zone``, the rig's ``dead_zone``), with u_max = (high - low) / 2 of the entry's
    bounds. The env behind sees the clipped command, so its own saturation flag (nmpc_gym's
    ``info["saturated"]``) no longer reports actions beyond the bounds.

    Args:
        env: the env; its action space must be a 1-D float ``Box`` with finite bounds.
        band: the dead zone's half-width [fraction of u_max], in [0, 1).
    """

    def __init__(self, env: gym.Env[Obs, Act], band: float) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, band=band)
        gym.ActionWrapper.__init__(self, env)
        space = _box("DeadZone", env.action_space, "action")
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"DeadZone needs finite action bounds (band is a fraction of them), got {space!r}")
        self.band = validation.real("DeadZone band [fraction of u_max]", band, nonneg=True)
        if not self.band < 1.0:
            raise ValueError(f"DeadZone band is a fraction of the action bound in [0, 1), got {band!r}")
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.u_max = (self._high - self._low) / 2.0
        self.half_widths = self.band * self.u_max  # [action units], the rig's expression
        self._dtype = space.dtype

    def action(self, action: Act) -> Act:
        u = np.asarray(action)
        if u.shape != self._low.shape or u.dtype.kind not in validation.REAL_KINDS or not np.all(np.isfinite(u)):
            raise ValueError(
                f"DeadZone takes finite real actions of shape {self._low.shape} (its action space), got {action!r}"
            )
        u = np.clip(u.astype(np.float64), self._low, self._high)
        out = np.array([dead_zone(float(x), float(b)) for x, b in zip(u, self.half_widths, strict=True)])
        return out.astype(self._dtype, copy=False)

"""What every agent shares: observation checks, timing, safe fallback, warm-up, the SB3 ``predict``
adapter, and building config dataclasses from flat keyword options."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from nmpc_gym import validation
from nmpc_gym.task import TrackingTask


class NumericalTrouble(Exception):
    """Raised inside a control law when its numbers cannot be trusted (handled by ``act``)."""


def _nested(cls: type) -> dict[str, type]:
    """Fields of a config dataclass whose values are themselves (tuning) dataclasses."""
    return {
        f.name: type(f.default)
        for f in dataclasses.fields(cls)
        if dataclasses.is_dataclass(f.default) and not isinstance(f.default, type)
    }


def option_names(cls: type) -> list[str]:
    """The flat keyword options of a config: its own fields and those of its nested tuning dataclasses."""
    nested = _nested(cls)
    names: list[str] = []
    for f in dataclasses.fields(cls):
        names += [g.name for g in dataclasses.fields(nested[f.name])] if f.name in nested else [f.name]
    return names


def option_defaults(cls: type) -> dict[str, Any]:
    """{flat option: default value} of a config (nested tunings flattened, as ``option_names``)."""
    nested = _nested(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in nested:
            out.update({g.name: getattr(f.default, g.name) for g in dataclasses.fields(nested[f.name])})
        else:
            out[f.name] = f.default
    return out


def sets_option(cls: type, options: dict[str, Any], name: str) -> bool:
    """Whether ``options`` set config ``cls``'s flat option ``name``: by name, or through the nested tuning that
    holds it given whole (``tuning=DMCTuning(...)`` sets ``horizon``)."""
    if name in options:
        return True
    return any(k in options and name in {g.name for g in dataclasses.fields(sub)} for k, sub in _nested(cls).items())


def build_config(cls: type, options: dict[str, Any], agent: str) -> Any:
    """A frozen config from flat options, e.g. ``horizon=30`` goes into ``cls.tuning`` (a ``DMCTuning``).

    A nested tuning can also be given whole (``tuning=DMCTuning(...)``). Unknown options raise with the
    list of valid ones; each dataclass validates its own values.
    """
    nested = _nested(cls)
    valid = option_names(cls)
    unknown = sorted(set(options) - set(valid) - set(nested))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for agent {agent!r}; valid options: {valid}")
    top: dict[str, Any] = {}
    defaults: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(cls)}
    for name, sub in nested.items():
        given = {k: v for k, v in options.items() if k in {g.name for g in dataclasses.fields(sub)}}
        if name in options:
            if given:
                raise ValueError(f"give {name}= or its fields {sorted(given)}, not both")
            if not isinstance(options[name], sub):
                raise ValueError(f"{name} must be a {sub.__name__}, got {options[name]!r}")
            top[name] = options[name]
        elif given:
            top[name] = dataclasses.replace(defaults[name], **given)
    top.update({k: v for k, v in options.items() if k not in top and k in defaults and k not in nested})
    return cls(**top)


def real_observation(obs: Any, dim: int) -> np.ndarray:
    """A finite float64 observation of shape (dim,); complex, string or non-finite data raise."""
    arr = np.asarray(obs)
    if arr.dtype.kind not in validation.REAL_KINDS:
        raise ValueError(f"observation must hold real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if arr.shape != (dim,):
        raise ValueError(f"observation must have shape ({dim},) for this task, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError("observation contains non-finite values")
    return arr


DEAD_ZONE_RAMP = 0.25  # the inverse's linear ramp about zero, as a fraction of the band (no jump at u = 0)


def dead_zone_inverse(u: np.ndarray, band: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """The command that makes an actuator with a dead zone of half-width ``band`` apply ``u``: u + band sign(u),
    the sign a linear ramp over ``DEAD_ZONE_RAMP`` x band about zero (a noisy u near 0 does not chatter by the
    full band), within the limits. The textbook actuator compensation (the dead-zone inverse)."""
    ramp = np.clip(u / np.maximum(DEAD_ZONE_RAMP * band, 1e-300), -1.0, 1.0)
    return np.clip(u + band * ramp, -u_max, u_max)


class AgentBase:
    """Base class of the controllers.

    Subclasses implement ``_reset()`` and ``_control(x, r_preview) -> u`` where ``x`` is the measured
    state and ``r_preview`` the reference preview (preview + 1, ny), and may raise ``NumericalTrouble``;
    ``act`` then returns the last input (saturated) and records the reason in ``last_info["fallback"]``.
    """

    name = "agent"

    def __init__(self, task: TrackingTask) -> None:
        self.task = task
        self.u_max = task.u_max
        self.u_prev = np.zeros(task.nu)
        self.last_info: dict[str, Any] = {"compute_time": 0.0, "fallback": None}
        # the state estimator / delay compensation (``agents.observer.Observer``; ``agents.make`` attaches it
        # for ``estimator=`` or ``delay_compensation=``); None: the control law gets the observed state
        self.observer: Any = None
        self.observer_tuning: Any = None  # the resolved ``EstimatorTuning`` of a model-based agent (``agents.make``)
        # the actuator's dead zone this agent inverts [input units per input] (``agents.make(..., dead_zone=)``,
        # e.g. an identified one); None: the command is the control law's input
        self.dead_zone: np.ndarray | None = None

    def reset(self, *, seed: int | None = None) -> None:
        """Start an episode (the MPC agents are deterministic; ``seed`` is accepted for the protocol)."""
        self.u_prev = np.zeros(self.task.nu)
        self.last_info = {"compute_time": 0.0, "fallback": None}
        if self.observer is not None:
            self.observer.reset()
        self._reset()

    def _reset(self) -> None:
        pass

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The input for one observation (physical units, within the limits); never NaN."""
        t0 = time.perf_counter()
        x, r_preview = self.task.split(real_observation(obs, self.task.obs_dim))
        self.last_info = {"fallback": None}
        if self.observer is not None:  # the estimate, predicted over the known delay (never NaN)
            x = self.observer.estimate(x, self.last_info)
        try:
            u = self._control(x, r_preview)
            if not np.isfinite(u).all():
                raise NumericalTrouble("non-finite input")
        except (NumericalTrouble, np.linalg.LinAlgError) as exc:
            u = np.clip(self.u_prev, -self.u_max, self.u_max)
            self.last_info["fallback"] = str(exc) or type(exc).__name__
            self._fallback()
        self.u_prev = u
        if self.observer is not None:
            self.observer.record(u)
        if self.dead_zone is not None:  # the torque the law asked for, through the actuator's dead zone
            u = dead_zone_inverse(u, self.dead_zone, self.u_max)
        self.last_info["compute_time"] = time.perf_counter() - t0
        return u.copy()

    def _fallback(self) -> None:
        """Hook: forget predictions that the fallback invalidated."""

    def warm_up(self) -> None:
        """Run every code path of ``act`` once on synthetic observations, then reset.

        Compiles (or loads from numba's disk cache) every kernel, including the box-constrained move
        that only runs when the input limits bind, so that no ``act`` of an episode ever compiles.
        ``agents.make`` calls it (a one-line message goes to stderr while a first compilation runs).
        """
        task = self.task
        x = np.array(task.plant.nominal_state, dtype=np.float64)
        y = x[task.output_index]
        amplitude = np.asarray(task.plant.references.amplitude, dtype=np.float64)
        for offset in (0.0, 10.0):  # at the reference, then so far away that the limits bind
            r = np.tile(y + offset * np.maximum(amplitude, 1e-3), task.preview + 1)
            obs = np.concatenate([x, r])
            for _ in range(3):  # first and later samples take different paths (Eq. 4 shift, phi)
                self.act(obs)
        self.reset()

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Stable-Baselines3's signature (one env: obs of shape (obs_dim,) or (1, obs_dim))."""
        obs = np.asarray(observation)
        batched = obs.ndim == 2
        if batched and obs.shape[0] != 1:
            raise ValueError(f"{type(self).__name__} is stateful and controls one env; got a batch of {obs.shape[0]}")
        if episode_start is not None and bool(np.asarray(episode_start).reshape(-1)[0]):
            self.reset()
        u = self.act(obs[0] if batched else obs)
        return (u[None, :] if batched else u), state


@contextlib.contextmanager
def compile_notice(agent: str, plant: str, after_s: float = 1.0) -> Iterator[None]:
    """Print one line to stderr if the enclosed construction takes longer than ``after_s`` (typically numba
    compiling on first use; also a CasADi solver or torch policy build)."""
    msg = (
        f"nmpc_gym: building the {agent} agent for the {plant} plant (on first use this compiles numba "
        "kernels, cached on disk afterwards)...\n"
    )
    timer = threading.Timer(after_s, lambda: (sys.stderr.write(msg), sys.stderr.flush()))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


class ZeroAgent(AgentBase):
    """Applies zero input (the open-loop plant): a floor for every comparison."""

    name = "zero"

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        return np.zeros(self.task.nu)

"""What every agent shares: observation checks, timing, safe fallback, the SB3 ``predict`` adapter."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from nmpc_gym.envs.base import TrackingTask


class NumericalTrouble(Exception):
    """Raised inside a control law when its numbers cannot be trusted (handled by ``act``)."""


def make_config(cls: type, options: dict[str, Any], agent: str) -> Any:
    """Build a frozen config dataclass, rejecting unknown options with the list of valid ones."""
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for agent {agent!r}; valid options: {valid}")
    return cls(**options)


def per_channel(name: str, value: Any, n: int, *, positive: bool = False, nonneg: bool = True) -> np.ndarray:
    """A float vector of length n from a scalar or a sequence, validated."""
    arr = np.array(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite number or {n} finite numbers, got {value!r}")
    if positive and np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return arr


def positive_float(name: str, value: Any) -> float:
    if not isinstance(value, (int, float, np.floating)) or isinstance(value, bool) or not np.isfinite(value) \
            or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def positive_int(name: str, value: Any) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


class AgentBase:
    """Base class of the controllers.

    Subclasses implement ``_reset()`` and ``_control(x, R) -> u`` where ``x`` is the measured state
    and ``R`` the reference preview (preview + 1, ny), and may raise ``NumericalTrouble``; ``act``
    then returns the last input (saturated) and records the reason in ``last_info["fallback"]``.
    """

    name = "agent"

    def __init__(self, task: TrackingTask) -> None:
        self.task = task
        self.u_max = task.u_max
        self.u_prev = np.zeros(task.nu)
        self.last_info: dict[str, Any] = {"compute_time": 0.0, "fallback": None}

    def reset(self, *, seed: int | None = None) -> None:
        """Start an episode (the MPC agents are deterministic; ``seed`` is accepted for the protocol)."""
        self.u_prev = np.zeros(self.task.nu)
        self.last_info = {"compute_time": 0.0, "fallback": None}
        self._reset()

    def _reset(self) -> None:
        pass

    def _control(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _check_obs(self, obs: Any) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.task.obs_dim,):
            raise ValueError(f"observation must have shape ({self.task.obs_dim},) for this task, got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("observation contains non-finite values")
        return obs

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The input for one observation (physical units, within the limits); never NaN."""
        t0 = time.perf_counter()
        x, R = self.task.split(self._check_obs(obs))
        self.last_info = {"fallback": None}
        try:
            u = self._control(x, R)
            if not np.isfinite(u).all():
                raise NumericalTrouble("non-finite input")
        except (NumericalTrouble, np.linalg.LinAlgError) as exc:
            u = np.clip(self.u_prev, -self.u_max, self.u_max)
            self.last_info["fallback"] = str(exc) or type(exc).__name__
            self._fallback()
        self.u_prev = u
        self.last_info["compute_time"] = time.perf_counter() - t0
        return u.copy()

    def _fallback(self) -> None:
        """Hook: forget predictions that the fallback invalidated."""

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Stable-Baselines3's signature (one env: obs of shape (obs_dim,) or (1, obs_dim))."""
        obs = np.asarray(observation)
        batched = obs.ndim == 2
        if batched and obs.shape[0] != 1:
            raise ValueError(f"{type(self).__name__} is stateful and controls one env; got a batch of {obs.shape[0]}")
        if episode_start is not None and bool(np.asarray(episode_start).reshape(-1)[0]):
            self.reset()
        u = self.act(obs[0] if batched else obs)
        return (u[None, :] if batched else u), state


class ZeroAgent(AgentBase):
    """Applies zero input (the open-loop plant): a floor for every comparison."""

    name = "zero"

    def _control(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        return np.zeros(self.task.nu)

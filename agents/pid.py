"""The PID baseline: one PID per output/input pair, derivative on measurement, anti-windup.

The PID law is this module's compiled kernel (``pid_step``, a template compiled per plant by
``nmpc_gym.dynamics.integrators.specialise``; PIDnMPC's closed-loop rollouts call it).
"""

from __future__ import annotations

import math

import types
from dataclasses import dataclass

import numpy as np

from agents.base import AgentBase
from nmpc_gym import validation
from nmpc_gym.dynamics import PlantDefinition
from nmpc_gym.dynamics.integrators import specialise
from nmpc_gym.task import TrackingTask

KERNELS = ("pid_step", "pid_step_rows")  # templates compiled per plant (``kernels_for``)

Gain = float | tuple[float, ...] | None


def pid_step(x, r, out, vel, kp, ki, kd, integral, dt, u_max):
    """One discrete PID update per output/input channel: e = r - y, derivative on the measured velocity.

    Anti-windup by conditional integration: ``integral`` (updated in place) is frozen while the input
    saturates and the error would drive it further out. Returns the saturated input.
    """
    n = out.shape[0]
    u = np.empty(n)
    for i in range(n):
        e = r[i] - x[out[i]]
        integ = integral[i] + e * dt
        v = kp[i] * e + ki[i] * integ - kd[i] * x[vel[i]]
        ui = min(max(v, -u_max[i]), u_max[i])
        if ui == v or e * v < 0.0:
            integral[i] = integ
        u[i] = ui
    return u


def pid_step_rows(X, R, rows, out, vel, kp, ki, kd, integrals, dt, u_max):
    """``pid_step`` for a batch of PID loops with the same gains in one call: row k of X (states) and R
    (setpoints) drives the loop whose integral is ``integrals[rows[k]]`` (updated in place); returns U (b, nu)."""
    U = np.empty((X.shape[0], out.shape[0]))
    for k in range(X.shape[0]):
        U[k] = pid_step(X[k], R[k], out, vel, kp, ki, kd, integrals[rows[k]], dt, u_max)
    return U


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


# [Hz] the derivative filter on estimated velocities: of 2 / 5 / 10 Hz, measured on both rig families, 5 Hz gave the
# lowest input variation at about the same error (docs/rig_ready.md compares no filter against it)
DERIVATIVE_CUTOFF = 5.0


@dataclass(frozen=True)
class PIDGains:
    """PID gains per channel: a number, one per channel, or None for the plant's defaults (``Plant.pid_gains``)."""

    kp: Gain = None
    ki: Gain = None
    kd: Gain = None

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            if value is not None:
                arr = validation.real_array(name, value)
                if arr.ndim > 1 or np.any(arr < 0):
                    raise ValueError(f"{name} must be a number >= 0 or one per channel, got {value!r}")

    def resolve(self, task: TrackingTask) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(kp, ki, kd) arrays for the task's channels, validated (>= 0)."""
        return tuple(
            validation.vector(name, default if given is None else given, task.nu, nonneg=True)
            for name, given, default in zip(
                ("kp", "ki", "kd"), (self.kp, self.ki, self.kd), task.plant.pid_gains, strict=True
            )
        )  # type: ignore[return-value]


@dataclass(frozen=True)
class PIDConfig:
    """Options of "pid".

    Attributes:
        pid: the gains (options kp, ki, kd).
        track_next: track r(t + dt) (the next sample) instead of r(t).
        derivative_cutoff: the first-order low-pass of the velocities the derivative term acts on [Hz]; 0: none
            (the measured velocity as it is). None (default): from the task's declared sensing: none where the
            velocities are exact, ``DERIVATIVE_CUTOFF`` where they are estimated (differences, noise, delays).
    """

    pid: PIDGains = PIDGains()
    track_next: bool = False
    derivative_cutoff: float | None = None

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.boolean("track_next", self.track_next)
        if self.derivative_cutoff is not None:
            validation.real("derivative_cutoff", self.derivative_cutoff, nonneg=True)

    def cutoff(self, task: TrackingTask) -> float:
        """The derivative filter's cutoff [Hz] on ``task`` (``derivative_cutoff`` resolved)."""
        if self.derivative_cutoff is not None:
            return float(self.derivative_cutoff)
        return 0.0 if task.sensing.exact else DERIVATIVE_CUTOFF


class PID:
    """Discrete PID on e = r - y with derivative on the measured velocity (no setpoint kick) and
    conditional-integration anti-windup (``pid_step`` compiled for the task's plant)."""

    def __init__(self, task: TrackingTask, gains: PIDGains) -> None:
        self.gains = gains.resolve(task)
        self.kp, self.ki, self.kd = self.gains
        self.dt = task.dt
        self.u_max = task.u_max
        self.out = task.output_index
        self.vel = np.array(task.plant.velocity_index, dtype=np.int64)
        self.integral = np.zeros(task.nu)
        self.plant = task.plant
        self._kernels = kernels_for(task.plant)

    def reset(self) -> None:
        self.integral = np.zeros_like(self.integral)

    def __call__(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The input for state x and setpoint r; updates the integral."""
        return self._kernels.pid_step(
            x, r, self.out, self.vel, self.kp, self.ki, self.kd, self.integral, self.dt, self.u_max
        )

    def batch(self, X: np.ndarray, R: np.ndarray, rows: np.ndarray, integrals: np.ndarray) -> np.ndarray:
        """The inputs U (b, nu) of b loops with these gains: states X (b, nx), setpoints R (b, ny), loop k's
        integral ``integrals[rows[k]]`` (updated in place; this PID's own integral is not used)."""
        return self._kernels.pid_step_rows(
            X, R, rows, self.out, self.vel, self.kp, self.ki, self.kd, integrals, self.dt, self.u_max
        )

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_kernels"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._kernels = kernels_for(self.plant)  # compiled kernels are looked up, not pickled


class PIDAgent(AgentBase):
    """The PID baseline; the derivative acts on the measured velocities through a first-order low-pass
    (``PIDConfig.derivative_cutoff``; none on exact sensing)."""

    name = "pid"

    def __init__(self, task: TrackingTask, cfg: PIDConfig) -> None:
        super().__init__(task)
        self.pid = PID(task, cfg.pid)
        if cfg.track_next and task.preview == 0:
            raise ValueError("track_next=True tracks r(t + dt), which needs preview >= 1; the env has preview = 0")
        self.row = 1 if cfg.track_next else 0
        self.derivative_cutoff = cfg.cutoff(task)
        # the filter's pole per period (exact discretisation of 1 / (1 + s / (2 pi fc)) with the input held)
        self._pole = math.exp(-2.0 * math.pi * self.derivative_cutoff * task.dt) if self.derivative_cutoff else 0.0
        self._vel = np.array(task.plant.velocity_index, dtype=np.int64)
        self._v: np.ndarray | None = None

    def _reset(self) -> None:
        self.pid.reset()
        self._v = None

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        if self.derivative_cutoff:
            v = x[self._vel]
            self._v = v.copy() if self._v is None else self._pole * self._v + (1.0 - self._pole) * v
            x = x.copy()
            x[self._vel] = self._v
        return self.pid(x, r_preview[self.row])

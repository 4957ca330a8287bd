"""The tracking task: everything an agent may know about an env, read from ``env.unwrapped.task``.

Every agent codes against this contract (the observation layout, the cost weights, the limits and the
plant); the env builds it, and nothing in it depends on Gymnasium.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nmpc_gym.dynamics import Model
from nmpc_gym.plants.base import Plant, PlantParams


VELOCITY_SENSING = ("true", "difference")  # the observed velocities: the true ones, or differenced positions


@dataclass(frozen=True)
class Sensing:
    """What the observation's state *is*, as a lab knows it from its datasheets and set-up (never an episode's hidden
    draw): ``task.sensing``. The ideal envs observe the exact state at once (``Sensing()``); ``gym.make(...,
    realism=...)`` declares its rig's sensing and timing (a rig family: its base rig, the lab's nominal values), and
    ``measurement_noise=`` / ``latency=`` add to it. A controller's default estimator reads it (``agents.make``'s
    ``estimator="auto"``).

    Attributes:
        position_quantum: the quantum of each position state (the plant's states that are not velocities, in state
            order) [position units], e.g. 2 pi / encoder counts; 0: exact. Empty: all exact.
        velocity: "true" (the observed velocities are the true ones) or "difference" (backward differences of the
            measured positions).
        velocity_cutoff: the first-order low-pass of the difference velocity [Hz]; 0: raw difference.
        noise: the standard deviation of a white measurement noise on each state [state units]; empty: none.
        latency: the nominal sense-to-actuation delay of the loop [s].
        sensor_delay: the observation is this many samples old [samples].
    """

    position_quantum: tuple[float, ...] = ()
    velocity: str = "true"
    velocity_cutoff: float = 0.0
    noise: tuple[float, ...] = ()
    latency: float = 0.0
    sensor_delay: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_quantum", tuple(float(q) for q in self.position_quantum))
        object.__setattr__(self, "noise", tuple(float(q) for q in self.noise))
        if self.velocity not in VELOCITY_SENSING:
            raise ValueError(f"sensing.velocity must be one of {list(VELOCITY_SENSING)}, got {self.velocity!r}")
        for name in ("position_quantum", "noise"):
            if any(not (math.isfinite(q) and q >= 0) for q in getattr(self, name)):
                raise ValueError(f"sensing.{name} takes finite numbers >= 0, got {getattr(self, name)!r}")
        for name in ("velocity_cutoff", "latency"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"sensing.{name} must be a finite number >= 0, got {v!r}")
        if isinstance(self.sensor_delay, bool) or self.sensor_delay != int(self.sensor_delay) or self.sensor_delay < 0:
            raise ValueError(f"sensing.sensor_delay must be an integer >= 0, got {self.sensor_delay!r}")
        object.__setattr__(self, "sensor_delay", int(self.sensor_delay))

    @property
    def exact(self) -> bool:
        """Whether the observation is the exact current state (nothing quantised, estimated, noisy or late)."""
        return (
            not any(self.position_quantum)
            and self.velocity == "true"
            and not any(self.noise)
            and self.latency == 0.0
            and self.sensor_delay == 0
        )

    def delay(self, dt: float) -> float:
        """The loop's nominal delay [s]: the latency plus the sensor delay's samples (what delay compensation
        predicts over)."""
        return self.latency + self.sensor_delay * dt

    def position_variances(self, positions: tuple[int, ...] | list[int]) -> np.ndarray:
        """The variance of each position reading, for the position states ``positions`` (state indices, in state
        order): its quantisation, quantum^2 / 12, plus the noise's variance; 0 where exact."""
        out = np.zeros(len(positions))
        for j, i in enumerate(positions):
            q = self.position_quantum[j] if j < len(self.position_quantum) else 0.0
            s = self.noise[i] if i < len(self.noise) else 0.0
            out[j] = q * q / 12.0 + s * s
        return out

    def describe(self) -> str:
        """One line for tables and logs."""
        if self.exact:
            return "exact"
        parts = []
        if any(self.position_quantum):
            parts.append("positions quantised " + ", ".join(f"{q:.3g}" for q in self.position_quantum))
        if self.velocity == "difference":
            cut = f", low-pass {self.velocity_cutoff:g} Hz" if self.velocity_cutoff else ""
            parts.append(f"velocities by difference{cut}")
        if any(self.noise):
            parts.append("noise " + ", ".join(f"{q:.3g}" for q in self.noise))
        if self.latency:
            parts.append(f"latency {1e3 * self.latency:g} ms")
        if self.sensor_delay:
            parts.append(f"sensor delay {self.sensor_delay} sample(s)")
        return "; ".join(parts)


EXACT = Sensing()


@dataclass(frozen=True, eq=False)
class TrackingTask:
    """Everything an agent may know about the task, read from ``env.unwrapped.task``.

    Observation layout: ``obs[state_slice]`` is the (measured) plant state, ``obs[reference_slice]``
    is the reference r(t + j dt) for j = 0..preview, time-major: reshape it to (preview + 1, ny)
    (row 0 is the reference at the current time). Stage cost (reward = -cost) after applying u:
    ``sum(output_weights * (y - r)**2) + sum(input_weights * u**2)`` with y, r at the new time.

    Attributes:
        plant: the plant definition (names, units, kernels, defaults).
        params: the plant's true parameters (the perfect-model choice for an agent).
        dt: control period [s]; substeps: the plant's RK4 steps per period.
        preview: number of future reference samples in the observation.
        u_max: symmetric input limits, |u_i| <= u_max[i] (physical units).
        output_weights, input_weights: stage-cost weights.
        operating_point: the output the named references are centred on.
        nx, ny, nu: state, output and input dimensions; output_index: y = x[output_index].
        sensing: what the observed state is (``Sensing``: exact on the ideal envs; quantised, estimated or late on
            a rig, as its lab declares it).
    """

    plant: Plant
    params: PlantParams
    dt: float
    substeps: int
    preview: int
    u_max: np.ndarray
    output_weights: np.ndarray
    input_weights: np.ndarray
    operating_point: np.ndarray
    nx: int
    ny: int
    nu: int
    output_index: np.ndarray
    sensing: Sensing = EXACT
    state_slice: slice = field(init=False)
    reference_slice: slice = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "state_slice", slice(0, self.nx))
        object.__setattr__(self, "reference_slice", slice(self.nx, self.nx + (self.preview + 1) * self.ny))

    @property
    def obs_dim(self) -> int:
        return self.nx + (self.preview + 1) * self.ny

    def split(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(state, reference preview of shape (preview + 1, ny)) views of an observation."""
        return obs[self.state_slice], obs[self.reference_slice].reshape(self.preview + 1, self.ny)

    def make_model(self, params: PlantParams | None = None, substeps: int | None = None) -> Model:
        """A compiled prediction model of this task (optionally with other params or sub-steps)."""
        return Model(
            self.plant,
            self.params if params is None else params,
            self.dt,
            self.substeps if substeps is None else substeps,
        )

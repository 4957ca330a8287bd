"""The tracking task: everything an agent may know about an env, read from ``env.unwrapped.task``.

Every agent codes against this contract (the observation layout, the cost weights, the limits and the
plant); the env builds it, and nothing in it depends on Gymnasium.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmpc_gym.dynamics import Model
from nmpc_gym.plants.base import Plant, PlantParams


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

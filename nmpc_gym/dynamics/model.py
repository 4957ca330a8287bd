"""Discrete-time models: the closed-form plant (compiled kernels) at a control period dt."""

from __future__ import annotations

import numpy as np

from nmpc_gym.dynamics import kernels
from nmpc_gym.dynamics.params import PlantParams


def check_integration(dt: float, substeps: int) -> None:
    """Validate a control period and the number of RK4 sub-steps per period."""
    if not isinstance(dt, (int, float)) or isinstance(dt, bool) or not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number > 0 (seconds), got {dt!r}")
    if not isinstance(substeps, (int, np.integer)) or isinstance(substeps, bool) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")


class Model:
    """Closed-form dynamics of a plant, integrated with RK4 at ``substeps`` steps per period ``dt``.

    This is both the plant of truth for the pendulum and Van der Pol envs and the prediction model of
    the MPC agents (possibly with mismatched ``params`` or other integration settings).

    Args:
        params: the plant's parameters; their class selects the dynamics.
        dt: control period [s]; the input is held over a period (zero-order hold).
        substeps: RK4 steps per period.
    """

    def __init__(self, params: PlantParams, dt: float, substeps: int = 2) -> None:
        if not isinstance(params, PlantParams):
            raise ValueError(f"params must be a PlantParams instance, got {type(params).__name__}")
        check_integration(dt, substeps)
        self.params = params
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.kind = params.KIND
        self.nx, self.nu, self.ny = params.nx, params.nu, params.ny
        self.output_index = np.array(params.OUTPUT_INDEX, dtype=np.int64)
        self.p_array = params.to_array()  # what the compiled kernels read
        self.h = self.dt / self.substeps  # RK4 step

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time derivative dx/dt."""
        return kernels.deriv(self.kind, np.asarray(x, float), np.asarray(u, float), self.p_array)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The state one control period later with ``u`` held (a new array)."""
        return kernels.rk4(self.kind, x, u, self.p_array, self.h, self.substeps)

    def rollout_outputs(self, x0: np.ndarray, U: np.ndarray, nsteps: int) -> np.ndarray:
        """Outputs of constant-input rollouts, shape (len(U), nsteps, ny); ``U`` is (B, nu)."""
        return kernels.rollout_outputs(self.kind, x0, U, self.p_array, self.h, self.substeps, nsteps,
                                       self.output_index)

    def input_gain(self, x: np.ndarray) -> np.ndarray:
        """B(x) with y'' = a(x) + B(x) u, shape (ny, nu)."""
        return kernels.input_gain(self.kind, x, self.p_array)

    def static_input(self, y: np.ndarray) -> np.ndarray:
        """The input holding the plant at rest at output ``y``."""
        return kernels.static_input(self.kind, np.asarray(y, float), self.p_array)

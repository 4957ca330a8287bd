"""Discrete-time models: a plant's compiled dynamics at a control period dt (RK4 with sub-steps)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from nmpc_gym import validation
from nmpc_gym.dynamics.integrators import specialise


class PlantDefinition(Protocol):
    """What the dynamics machinery reads of a plant definition; ``nmpc_gym.plants.Plant`` satisfies it.

    Defined here so that imports go one way: ``nmpc_gym.plants`` builds on ``nmpc_gym.dynamics``, never
    the reverse.
    """

    @property
    def name(self) -> str: ...

    @property
    def params_type(self) -> Any: ...  # a params dataclass type (``field_names``, ``from_array``)

    @property
    def deriv(self) -> Any: ...  # the compiled f(x, u, p, out)

    @property
    def output_index(self) -> tuple[int, ...]: ...

    @property
    def velocity_index(self) -> tuple[int, ...]: ...

    @property
    def symbolic(self) -> Any: ...  # CasADi expressions of f, or None

    @property
    def nx(self) -> int: ...

    @property
    def nu(self) -> int: ...

    @property
    def ny(self) -> int: ...

    def rest_state(self, y: np.ndarray) -> np.ndarray: ...


def check_integration(dt: float, substeps: int) -> tuple[float, int]:
    """Validate a control period [s] and the number of RK4 sub-steps per period."""
    return validation.real("dt", dt, positive=True), validation.integer("substeps", substeps, minimum=1)


class Model:
    """A plant's compiled dynamics, integrated with RK4 at ``substeps`` steps per period ``dt``.

    This is both the plant of truth of the closed-form envs and the prediction model of the MPC agents
    (possibly with mismatched ``params`` or other integration settings).

    Args:
        plant: the plant definition (its ``deriv`` kernel and signal layout), a ``nmpc_gym.plants.Plant``.
        params: parameters of that plant (a ``plant.params_type``, packed by its ``to_array()``).
        dt: control period [s]; the input is held over a period (zero-order hold).
        substeps: RK4 steps per period.
    """

    def __init__(self, plant: PlantDefinition, params: Any, dt: float, substeps: int = 2) -> None:
        if not isinstance(params, plant.params_type):
            raise ValueError(
                f"params must be a {plant.params_type.__name__} for plant {plant.name!r}, got {type(params).__name__}"
            )
        self.plant = plant
        self.params = params
        self.dt, self.substeps = check_integration(dt, substeps)
        self.nx, self.nu, self.ny = plant.nx, plant.nu, plant.ny
        self.output_index = np.array(plant.output_index, dtype=np.int64)
        self.velocity_index = np.array(plant.velocity_index, dtype=np.int64)
        self.p_array = params.to_array()  # what the compiled kernels read
        self.rk4_step = self.dt / self.substeps
        self._k = specialise(plant.deriv)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_k"]  # compiled kernels are looked up again from the plant
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._k = specialise(self.plant.deriv)

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time derivative dx/dt (a new array)."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        out = np.empty_like(x)
        self._k.deriv(x, np.ascontiguousarray(u, dtype=np.float64), self.p_array, out)
        return out

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The state one control period later with ``u`` held (a new array)."""
        return self._k.rk4(x, u, self.p_array, self.rk4_step, self.substeps)

    def advance(self, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """The state after one RK4 step of any size ``h`` [s] with ``u`` held (a new array); with h equal to
        ``rk4_step`` the same arithmetic as each sub-step of ``step`` (an env's latency splits a sub-step)."""
        return self._k.rk4(x, u, self.p_array, h, 1)

    def rollout_outputs(self, x0: np.ndarray, U: np.ndarray, nsteps: int) -> np.ndarray:
        """Outputs of constant-input rollouts, shape (len(U), nsteps, ny); ``U`` is (B, nu)."""
        return self._k.rollout_outputs(x0, U, self.p_array, self.rk4_step, self.substeps, nsteps, self.output_index)

    def input_gain(self, x: np.ndarray) -> np.ndarray:
        """B(x) with y'' = a(x) + B(x) u, shape (ny, nu)."""
        return self._k.input_gain(x, self.p_array, self.nu, self.velocity_index)

    def static_input(self, y: np.ndarray) -> np.ndarray:
        """The input holding the plant at rest at output ``y`` (``plant.rest_state(y)``).

        Newton's method on the output accelerations with the Jacobian ``input_gain``: one iteration
        for input-affine plants (the gravity torque of the arm, -m g l sin(theta) of the pendulum).
        """
        x = self.plant.rest_state(np.asarray(y, dtype=np.float64))
        u = np.zeros(self.nu)
        for _ in range(20):
            acc = self.f(x, u)[self.velocity_index]
            if np.abs(acc).max() <= 1e-13 * (1.0 + np.abs(u).max()):
                return u
            u = u - np.linalg.solve(self.input_gain(x), acc)
        if np.abs(self.f(x, u)[self.velocity_index]).max() <= 1e-9 * (1.0 + np.abs(u).max()):
            return u
        raise ValueError(
            f"no input holds plant {self.plant.name!r} at rest at output y = {np.asarray(y).tolist()} "
            "(Newton's method did not converge)"
        )

    def warm_up(self) -> None:
        """Call every compiled kernel of the model once, so that no later call compiles (or loads the disk cache).

        The kernels controllers build on the model (``agents/``) are theirs to warm: ``agents.make`` builds and
        warms the agent after this.
        """
        x = self.plant.rest_state(np.zeros(self.ny))
        u = np.zeros((2, self.nu))
        self.f(x, u[0])
        self.step(x, u[0])
        self.rollout_outputs(x, u, 2)
        self.input_gain(x)

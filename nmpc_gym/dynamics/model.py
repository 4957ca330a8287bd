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

    def rollout_outputs(self, x0: np.ndarray, U: np.ndarray, nsteps: int) -> np.ndarray:
        """Outputs of constant-input rollouts, shape (len(U), nsteps, ny); ``U`` is (B, nu)."""
        return self._k.rollout_outputs(x0, U, self.p_array, self.rk4_step, self.substeps, nsteps, self.output_index)

    def closed_loop_rollouts(
        self,
        x0: np.ndarray,
        integral0: np.ndarray,
        V: np.ndarray,
        nsteps: int,
        gains: tuple[np.ndarray, np.ndarray, np.ndarray],
        u_max: np.ndarray,
    ) -> np.ndarray:
        """Outputs (len(V), nsteps, ny) of the plant under the PID loop (gains kp, ki, kd per channel).

        The PID starts from ``integral0`` and tracks setpoint ``V[b]``, held, in rollout b.
        """
        kp, ki, kd = gains
        return self._k.closed_loop_rollouts(
            x0,
            integral0,
            V,
            self.p_array,
            self.rk4_step,
            self.substeps,
            nsteps,
            self.output_index,
            self.velocity_index,
            kp,
            ki,
            kd,
            self.dt,
            u_max,
        )

    def input_gain(self, x: np.ndarray) -> np.ndarray:
        """B(x) with y'' = a(x) + B(x) u, shape (ny, nu)."""
        return self._k.input_gain(x, self.p_array, self.nu, self.velocity_index)

    def reference_input_excess(self, r_preview: np.ndarray, n: int, u_max: np.ndarray) -> float:
        """Share of the next n previewed samples that the limits cannot follow: their feed-forward input
        (the one that keeps the output exactly on r, from the state (r, r')) exceeds ``u_max``.

        ``r_preview`` is (>= n + 2, ny), row 0 the current time. Meaningful for plants whose state is
        (outputs, their velocities), as all shipped plants.
        """
        return self._k.reference_input_excess(
            r_preview, self.dt, self.p_array, self.output_index, self.velocity_index, self.nx, self.nu, u_max, n
        )

    def shooting_sensitivities(
        self, x0: np.ndarray, U: np.ndarray, d: np.ndarray, eps: float = 1e-7
    ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs Y (N, ny) along the inputs U (N, nu) + d from x0, and G = dY/dU (N ny, N nu)."""
        return self._k.shooting_sensitivities(
            x0, U, d, self.p_array, self.rk4_step, self.substeps, self.output_index, eps
        )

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
        """Call every compiled kernel once, so that no later call compiles (or loads the disk cache)."""
        x = self.plant.rest_state(np.zeros(self.ny))
        u = np.zeros((2, self.nu))
        self.f(x, u[0])
        self.step(x, u[0])
        self.rollout_outputs(x, u, 2)
        gains = (np.ones(self.nu), np.ones(self.nu), np.ones(self.nu))
        self.closed_loop_rollouts(x, np.zeros(self.nu), np.zeros((2, self.ny)), 2, gains, np.ones(self.nu))
        self.input_gain(x)
        self.reference_input_excess(np.zeros((4, self.ny)), 2, np.ones(self.nu))
        self.shooting_sensitivities(x, u, np.zeros(self.nu))

"""The reference-tracking environment shared by the three plants; plant modules only configure it."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numba import njit

from nmpc_gym.dynamics import Model, PlantParams, check_integration
from nmpc_gym.envs.rendering import Canvas, HumanWindow
from nmpc_gym.references import BASE_REFERENCES, ReferenceProfile, ReferenceSpec, build_reference


@dataclass(frozen=True, eq=False)
class TrackingTask:
    """Everything an agent may know about the task, read from ``env.unwrapped.task``.

    Observation layout: ``obs[state_slice]`` is the (measured) plant state, ``obs[reference_slice]``
    is the reference r(t + j dt) for j = 0..preview, time-major: reshape it to (preview + 1, ny)
    (row 0 is the reference at the current time). Stage cost (reward = -cost) after applying u:
    ``sum(output_weights * (y - r)**2) + sum(input_weights * u**2)`` with y, r at the new time.

    Attributes:
        params: the plant's true parameters (the perfect-model choice for an agent).
        dt: control period [s]; substeps: the plant's RK4 steps per period.
        preview: number of future reference samples in the observation.
        u_max: symmetric input limits, |u_i| <= u_max[i] (physical units).
        output_weights, input_weights: stage-cost weights.
        operating_point: the output the named references are centred on.
        nx, ny, nu: state, output and input dimensions; output_index: y = x[output_index].
    """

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
        """A closed-form prediction model of this task (optionally with other params or sub-steps)."""
        return Model(self.params if params is None else params, self.dt,
                     self.substeps if substeps is None else substeps)


def _vector(name: str, value: Any, n: int, *, nonneg: bool = True) -> np.ndarray:
    """A float vector of length n from a scalar or a sequence, validated."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or a sequence of {n} numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a number or have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or (nonneg and np.any(arr < 0)):
        raise ValueError(f"{name} must be finite{' and >= 0' if nonneg else ''}, got {arr.tolist()}")
    return arr


class TrackingEnv(gym.Env[np.ndarray, np.ndarray]):
    """Base class: a plant tracking a reference, observed with a preview of that reference.

    Subclasses set the class attributes below and implement ``_make_plant`` and ``_draw``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "human"], "render_fps": 50}

    PARAMS_TYPE: ClassVar[type[PlantParams]]
    PROFILE: ClassVar[ReferenceProfile]
    NOMINAL_STATE: ClassVar[tuple[float, ...]]
    INITIAL_STATE_RANGE: ClassVar[tuple[float, ...]]
    STATE_LIMIT: ClassVar[tuple[float, ...]]
    OUTPUT_WEIGHTS: ClassVar[tuple[float, ...]]
    INPUT_WEIGHTS: ClassVar[tuple[float, ...]]
    SUBSTEPS: ClassVar[int] = 2
    DEFAULT_PREVIEW: ClassVar[int] = 50

    def __init__(
        self,
        *,
        params: PlantParams | None = None,
        reference: ReferenceSpec = "random",
        preview: int = DEFAULT_PREVIEW,
        dt: float = 0.01,
        substeps: int | None = None,
        duration: float = 6.0,
        initial_state_range: float | np.ndarray | None = None,
        measurement_noise: float | np.ndarray = 0.0,
        input_disturbance: float | np.ndarray = 0.0,
        disturbance_start: float = 0.0,
        render_mode: str | None = None,
    ) -> None:
        params = self.PARAMS_TYPE() if params is None else params
        if not isinstance(params, self.PARAMS_TYPE):
            raise ValueError(f"params must be a {self.PARAMS_TYPE.__name__}, got {type(params).__name__}")
        substeps = self.SUBSTEPS if substeps is None else substeps
        check_integration(dt, substeps)
        if not isinstance(preview, (int, np.integer)) or isinstance(preview, bool) or preview < 0:
            raise ValueError(f"preview must be an integer >= 0 (reference samples), got {preview!r}")
        if not isinstance(duration, (int, float)) or not np.isfinite(duration) or duration < dt:
            raise ValueError(f"duration must be a number of seconds >= dt = {dt}, got {duration!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if not (isinstance(reference, str) or callable(reference)):
            reference = np.array(reference, dtype=np.float64)  # keep a private copy
        if not isinstance(disturbance_start, (int, float)) or not np.isfinite(disturbance_start):
            raise ValueError(f"disturbance_start must be a finite number of seconds, got {disturbance_start!r}")
        nx, nu, ny = params.nx, params.nu, params.ny
        self.params = params
        self.dt = float(dt)
        self.duration = float(duration)
        self.n_steps = int(round(self.duration / self.dt))
        self.reference = reference
        if isinstance(reference, str) and reference not in self.reference_names:
            raise ValueError(f"unknown reference {reference!r}; valid names: {list(self.reference_names)}, "
                             "or a callable r(t), or an array of samples")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}  # real time in "human" mode
        self.initial_state_range = _vector(
            "initial_state_range", self.INITIAL_STATE_RANGE if initial_state_range is None else initial_state_range, nx)
        self.measurement_noise = _vector("measurement_noise", measurement_noise, nx)
        self.input_disturbance = _vector("input_disturbance", input_disturbance, nu, nonneg=False)
        self.disturbance_start = float(disturbance_start)
        self.task = TrackingTask(
            params=params, dt=self.dt, substeps=int(substeps), preview=int(preview), u_max=params.u_max,
            output_weights=np.array(self.OUTPUT_WEIGHTS, float), input_weights=np.array(self.INPUT_WEIGHTS, float),
            operating_point=np.array(self.PROFILE.operating_point, float), nx=nx, ny=ny, nu=nu,
            output_index=np.array(params.OUTPUT_INDEX, dtype=np.int64))
        self._plant = self._make_plant()
        self._x_limit = np.array(self.STATE_LIMIT, float)
        self._r_limit = self._x_limit[self.task.output_index]
        obs_high = np.concatenate([self._x_limit, np.tile(self._r_limit, preview + 1)])
        self.observation_space = gym.spaces.Box(-obs_high, obs_high, dtype=np.float64)
        self.action_space = gym.spaces.Box(-params.u_max, params.u_max, dtype=np.float64)
        # hot-path constants
        self._u_shape = (nu,)
        self._u_max = params.u_max
        self._out = self.task.output_index
        self._Q, self._R = self.task.output_weights, self.task.input_weights
        self._ny, self._n_ref = ny, (preview + 1) * ny
        self._noisy = bool(np.any(self.measurement_noise > 0))
        self._k_dist = int(np.ceil(self.disturbance_start / self.dt - 1e-9))  # first disturbed period
        self._disturbed = bool(np.any(self.input_disturbance != 0))
        self._x = np.array(self.NOMINAL_STATE, float)
        self._k = 0
        self._ref = np.zeros(0)
        self._y_meas = self._x[self._out]
        self._window: HumanWindow | None = None

    # -- plant-specific hooks ---------------------------------------------------------------------
    def _make_plant(self) -> Any:
        """An object with ``step(x, u) -> x_next``; the closed-form kernels by default."""
        return self.task.make_model()

    def _paths(self) -> Mapping[str, Callable[[np.ndarray], np.ndarray]]:
        """Extra named references of this plant."""
        return {}

    @property
    def reference_names(self) -> tuple[str, ...]:
        """The named references this env accepts."""
        return BASE_REFERENCES + tuple(self._paths())

    def _draw(self, canvas: Canvas, x: np.ndarray, r: np.ndarray) -> None:  # pragma: no cover
        raise NotImplementedError

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode. ``options={"initial_state": x0}`` sets the initial state exactly."""
        super().reset(seed=seed)
        options = dict(options or {})
        x0 = options.pop("initial_state", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; valid: ['initial_state']")
        if x0 is None:
            noise = self.np_random.uniform(-1.0, 1.0, self.task.nx)
            x0 = np.array(self.NOMINAL_STATE) + noise * self.initial_state_range
        else:
            x0 = _vector("initial_state", x0, self.task.nx, nonneg=False)
            if np.any(np.abs(x0) > self._x_limit):
                raise ValueError(f"initial_state {x0.tolist()} is outside the state limits +-{self._x_limit.tolist()}")
        t = self.dt * np.arange(self.n_steps + self.task.preview + 1)
        r = build_reference(self.reference, t, self.PROFILE, self.np_random, self._paths())
        if np.any(np.abs(r) > self._r_limit):
            raise ValueError(f"the reference leaves the output limits +-{self._r_limit.tolist()} "
                             f"(max |r| = {np.abs(r).max(axis=0).tolist()})")
        self._ref = r.reshape(-1)
        self._x = np.array(x0, dtype=np.float64)
        self._k = 0
        obs = self._observe()
        info = self._info(0.0, False, False)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action: np.ndarray):
        u = np.asarray(action, dtype=np.float64)
        if u.shape != self._u_shape:
            raise ValueError(f"action must have shape {self._u_shape} (inputs {list(self.params.INPUT_NAMES)}), "
                             f"got shape {u.shape}")
        u_sat, finite, saturated = _saturate(u, self._u_max)
        if not finite:
            raise ValueError(f"action must be finite, got {u.tolist()}")
        disturbed = self._disturbed and self._k >= self._k_dist
        x = self._plant.step(self._x, u_sat + self.input_disturbance if disturbed else u_sat)
        self._k += 1
        cost, diverged = _stage(x, u_sat, self._ref, self._k, self._out, self._Q, self._R, self._x_limit)
        if diverged:
            x = np.clip(np.nan_to_num(x, nan=0.0), -self._x_limit, self._x_limit)
            cost, _ = _stage(x, u_sat, self._ref, self._k, self._out, self._Q, self._R, self._x_limit)
        self._x = x
        obs = self._observe()
        info = self._info(cost, saturated, diverged)
        if self.render_mode == "human":
            self.render()
        return obs, -cost, diverged, self._k >= self.n_steps, info

    def _observe(self) -> np.ndarray:
        x = self._x
        if self._noisy:
            x = x + self.measurement_noise * self.np_random.standard_normal(self.task.nx)
            x = np.clip(x, -self._x_limit, self._x_limit)
        self._y_meas = x[self._out]
        k = self._k * self._ny
        return np.concatenate((x, self._ref[k:k + self._n_ref]))

    def _info(self, cost: float, saturated: bool, diverged: bool) -> dict[str, Any]:
        k = self._k * self._ny
        return {"state": self._x.copy(), "output": self._y_meas, "reference": self._ref[k:k + self._ny].copy(),
                "time": self._k * self.dt, "stage_cost": cost, "saturated": saturated, "diverged": diverged}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human'")
            return None
        canvas = self._canvas()
        k = min(self._k, max(len(self._ref) // self._ny - 1, 0)) * self._ny
        r = self._ref[k:k + self._ny] if len(self._ref) else self._x[self._out]
        self._draw(canvas, self._x, r)
        frame = canvas.image
        if self.render_mode == "human":
            if self._window is None:
                self._window = HumanWindow(frame.shape[0], self.metadata["render_fps"])
            self._window.show(frame)
            return None
        return frame

    def _canvas(self) -> Canvas:
        return Canvas()

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


@njit(cache=True)
def _saturate(u, u_max):
    """(saturated copy of u, all finite, any saturated) in one compiled call."""
    out = np.empty_like(u)
    finite, sat = True, False
    for i in range(u.shape[0]):
        v = u[i]
        if not np.isfinite(v):
            finite = False
        if v > u_max[i]:
            v, sat = u_max[i], True
        elif v < -u_max[i]:
            v, sat = -u_max[i], True
        out[i] = v
    return out, finite, sat


@njit(cache=True)
def _stage(x, u, ref, k, out_idx, Q, R, x_limit):
    """(stage cost at step k, state out of bounds or non-finite) in one compiled call."""
    ny = out_idx.shape[0]
    cost = 0.0
    for j in range(ny):
        e = x[out_idx[j]] - ref[k * ny + j]
        cost += Q[j] * e * e
    for i in range(u.shape[0]):
        cost += R[i] * u[i] * u[i]
    bad = False
    for i in range(x.shape[0]):
        if not (abs(x[i]) <= x_limit[i]):  # also true for NaN
            bad = True
    return cost, bad

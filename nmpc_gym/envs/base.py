"""The reference-tracking environment shared by every plant; a plant definition configures it."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numba import njit

from nmpc_gym import realism as rigs
from nmpc_gym import validation
from nmpc_gym.dynamics import Model, check_integration
from nmpc_gym.envs.rendering import Canvas, HumanWindow
from nmpc_gym.envs.step import JIT, LAT, OVR, SDELAY, StepRows
from nmpc_gym.plants.base import Plant, PlantParams
from nmpc_gym.references import BASE_REFERENCES, ReferenceSpec, build_reference, random_steps_and_segments
from nmpc_gym.task import Sensing, TrackingTask

DYNAMICS = (None, "truth", "compiled")  # None: the plant of truth (single env) / its compiled counterpart (batch)
MAX_SAMPLES = 10_000_000  # longest reference table an env tabulates (duration / dt + preview + 1)


class TrackingEnv(gym.Env[np.ndarray, np.ndarray]):
    """A plant tracking a reference, observed with a preview of that reference.

    The shipped envs are thin subclasses that set ``PLANT`` and document it in Gymnasium's sections; any
    other ``Plant`` works through ``TrackingEnv(plant, ...)`` or ``nmpc_gym.register_plant_env``. The
    keyword arguments are listed, with their defaults, in each shipped env's Arguments table, which
    ``nmpc_gym.envs.docs.document_env`` generates from this signature and ``nmpc_gym.envs.docs.ARGUMENTS``
    (the site's Environments page, docs/envs.md, shows them).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 50}  # an instance sets its fps
    PLANT: ClassVar[Plant | None] = None
    DEFAULT_PREVIEW: ClassVar[int] = 50

    def __init__(
        self,
        plant: Plant | None = None,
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
        disturbance_range: float = 0.0,
        randomize: Mapping[str, tuple[float, float]] | None = None,
        latency: float = 0.0,
        realism: rigs.Realism | rigs.RigFamily | str | None = None,
        dynamics: str | None = None,
        render_mode: str | None = None,
    ) -> None:
        if plant is not None and self.PLANT is not None and plant is not self.PLANT:
            raise ValueError(
                f"{type(self).__name__} simulates the {self.PLANT.name!r} plant; for another plant use "
                "TrackingEnv(plant, ...) or nmpc_gym.register_plant_env, not plant="
            )
        plant = self.PLANT if plant is None else plant
        if not isinstance(plant, Plant):
            raise ValueError(f"plant must be a nmpc_gym.plants.Plant, got {plant!r}")
        params = plant.params_type() if params is None else params
        if not isinstance(params, plant.params_type):
            raise ValueError(f"params must be a {plant.params_type.__name__}, got {type(params).__name__}")
        dt, substeps = check_integration(dt, plant.substeps if substeps is None else substeps)
        preview = validation.integer("preview", preview, minimum=0)
        duration = validation.real("duration", duration)
        if duration < dt:
            raise ValueError(f"duration must be a number of seconds >= dt = {dt}, got {duration!r}")
        n_steps = int(round(duration / dt))
        if n_steps + preview + 1 > MAX_SAMPLES:
            raise ValueError(
                f"duration = {duration!r} s at dt = {dt} s is {n_steps} samples: more than the "
                f"{MAX_SAMPLES} this env can tabulate; shorten the episode or raise dt"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {list(DYNAMICS)}, got {dynamics!r}")
        self.dynamics = dynamics
        self.plant = plant
        self.params = params  # the true plant of the current episode
        self.nominal_params = params
        self.randomize = self._check_randomize(plant, params, randomize)
        self.dt = dt
        self.duration = duration
        self.n_steps = n_steps
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}  # real time in "human" mode
        nx, nu, ny = plant.nx, plant.nu, plant.ny
        self.initial_state_range = validation.vector(
            "initial_state_range",
            plant.initial_state_range if initial_state_range is None else initial_state_range,
            nx,
            nonneg=True,
        )
        self.measurement_noise = validation.vector("measurement_noise", measurement_noise, nx, nonneg=True)
        self.input_disturbance = validation.vector("input_disturbance", input_disturbance, nu)
        self.disturbance_start = validation.real("disturbance_start", disturbance_start)
        self.disturbance_range = validation.real("disturbance_range", disturbance_range, nonneg=True)
        if self.disturbance_range > 1.0:
            raise ValueError(f"disturbance_range is a fraction of the input limit in [0, 1], got {disturbance_range!r}")
        self.latency = validation.real("latency", latency, nonneg=True)
        u_max = plant.u_max(params)
        self.realism, self.rig_plan = self._check_realism(realism, dt)
        plan = self.kernel_plan  # the rig's largest latency and sensor delay bound the env's latency
        highest = plan[0].copy()
        highest[plan[1]] = np.maximum(highest[plan[1]], plan[3])
        self._rig_latency, self._rig_sensor_delay = float(highest[LAT]), int(highest[SDELAY])
        self._check_timing(self.latency)
        self.task = TrackingTask(
            plant=plant,
            params=params,
            dt=self.dt,
            substeps=substeps,
            preview=preview,
            u_max=u_max,
            output_weights=np.array(plant.output_weights),
            input_weights=np.array(plant.input_weights),
            operating_point=np.array(plant.references.operating_point, float),
            nx=nx,
            ny=ny,
            nu=nu,
            output_index=np.array(plant.output_index, dtype=np.int64),
            sensing=declared_sensing(self.realism, plant, dt, self.measurement_noise, self.latency),
        )
        self._simulator = self._make_simulator()
        self._pieces: dict[float, Any] = {}  # RK4 steps of h = key [s] for a truth without advance(); by a latency
        self._pieces_buffer = (np.zeros(0), np.zeros((0, nu)))
        self._x_limit = np.array(plant.state_limit, float)
        self._r_limit = self._x_limit[self.task.output_index]
        self._paths = plant.paths(params)
        self._t = self.dt * np.arange(self.n_steps + preview + 1)  # the reference table's sample times
        self.reference = reference
        self.reference_name: str | None = reference if isinstance(reference, str) else None
        self._mixture: tuple[tuple[str, ...], np.ndarray] | None = None
        self._fixed_ref = self._tabulate_fixed_reference(reference)
        obs_high = np.concatenate([self._x_limit, np.tile(self._r_limit, preview + 1)])
        self.observation_space = gym.spaces.Box(-obs_high, obs_high, dtype=np.float64)
        self.action_space = gym.spaces.Box(-u_max, u_max, dtype=np.float64)
        # hot-path constants
        self._u_shape = (nu,)
        self._u_max = u_max
        self._out = self.task.output_index
        self._output_w, self._input_w = self.task.output_weights, self.task.input_weights
        self._ny, self._n_ref = ny, (preview + 1) * ny
        self._noisy = bool(np.any(self.measurement_noise > 0))
        self._k_dist = int(np.ceil(self.disturbance_start / self.dt - 1e-9))  # first disturbed period
        self._disturbed = bool(np.any(self.input_disturbance != 0)) or self.disturbance_range > 0.0
        self._dist_range = self.disturbance_range * u_max  # the half-width of the drawn disturbance, per input
        self._dist = self.input_disturbance  # this episode's disturbance (drawn with disturbance_range)
        self._x = np.array(plant.nominal_state, float)
        self._k = 0
        self._done = True  # no episode until reset()
        self._ref = np.zeros(0)
        self._y_meas = self._x[self._out]
        self._window: HumanWindow | None = None
        self._h = self.dt / substeps  # integration sub-step (a latency splits one at the switching instant)
        self._start_step()

    def _start_step(self) -> None:
        """The compiled step's row of this env (``StepRows``), every kernel compiled (or loaded from numba's cache)
        now, not in the first step (0.5 s on an empty cache)."""
        nx, nu, ny = self.task.nx, self.task.nu, self.task.ny
        _stage(self._x, np.zeros(nu), np.zeros(2 * ny), 1, self._out, self._output_w, self._input_w, self._x_limit)
        _saturate(np.zeros(nu), self._u_max)
        self._simulator.step(self._x, np.zeros(nu))
        random_steps_and_segments(np.zeros(2), np.zeros(ny), np.ones(ny), np.random.default_rng(0))  # its table too
        # every env steps through the compiled step (nmpc_gym.envs.step), a batch of one; an ideal env whose plant of
        # truth is not the compiled model (the arm's Pinocchio) integrates the step's pieces with that truth instead
        self._rig = StepRows(1, self)
        self._in_kernel = self.rig_plan is not None or isinstance(self._simulator, Model)
        self._rig_P = self.params.to_array()[None]
        self._rig_X = np.zeros((1, nx))
        self._rig_dist = (self.input_disturbance if self._disturbed else np.zeros(nu))[None]
        self._rig_out = (np.empty((1, self.task.obs_dim)), np.zeros((1, 4)))
        self._rig_ref = np.zeros((1, (self.n_steps + self.task.preview + 1) * ny))
        self._rig_draws = False
        self._hold = np.zeros(nu)
        self._active = (np.zeros(1, dtype=np.bool_), np.ones(1, dtype=np.bool_))
        # compiled (or loaded from numba's cache) now, not in the first step
        self._rig_step(np.zeros(nu), active=False)
        self._rig.draw(0, np.random.default_rng(0))
        self._rig.start(np.zeros(0, dtype=np.int64), self._rig_X)
        if not self._in_kernel:  # the plant of truth's pieces (compiled only for the envs that use them)
            self._truth_pieces(np.zeros(nu))
            self._rig.I[0, 1] = 0  # that warm-up's command leaves the queue

    # -- plant-specific hooks ---------------------------------------------------------------------
    def _make_simulator(self, dt: float | None = None, substeps: int | None = None) -> Any:
        """An object with ``step(x, u) -> x_next`` over a period dt (the env's by default): the plant of
        truth, or the compiled model with ``dynamics="compiled"``."""
        dt = self.dt if dt is None else dt
        substeps = self.task.substeps if substeps is None else substeps
        if self.dynamics == "compiled":
            return Model(self.plant, self.params, dt, substeps)
        return self._make_truth(dt, substeps)

    def _make_truth(self, dt: float, substeps: int) -> Any:
        """The plant definition's plant of truth (the arm: Pinocchio)."""
        return self.plant.make_truth(self.params, dt, substeps)

    @property
    def reference_names(self) -> tuple[str, ...]:
        """The named references this env accepts."""
        return BASE_REFERENCES + tuple(self._paths)

    @staticmethod
    def _check_randomize(
        plant: Plant, params: PlantParams, randomize: Mapping[str, tuple[float, float]] | None
    ) -> dict[str, tuple[float, float]]:
        """{field: (low, high)} factors on the nominal params, validated (every draw must be valid params)."""
        if randomize is None:
            return {}
        if not isinstance(randomize, Mapping):
            raise ValueError(
                f"randomize must map params fields to (low, high) factors, e.g. {{'m': (0.7, 1.3)}}, got {randomize!r}"
            )
        fields = plant.params_type.field_names()
        out = {}
        for name, bounds in randomize.items():
            if name not in fields:
                raise ValueError(
                    f"randomize: unknown {plant.params_type.__name__} field {name!r}; valid: {list(fields)}"
                )
            if name in plant.limit_fields:
                raise ValueError(
                    f"randomize: {name!r} sets the action space's limits, which cannot change between "
                    f"episodes; randomizable: {[f for f in fields if f not in plant.limit_fields]}"
                )
            try:
                low, high = (validation.real(f"randomize[{name!r}]", v, positive=True) for v in bounds)
            except (TypeError, ValueError):
                raise ValueError(f"randomize[{name!r}] must be (low, high) factors > 0, got {bounds!r}") from None
            if low > high:
                raise ValueError(f"randomize[{name!r}] needs low <= high, got {bounds!r}")
            out[name] = (low, high)
        for corner in (0, 1):  # both ends of every range must give valid params (their validation runs here)
            dataclasses.replace(params, **{k: v[corner] * getattr(params, k) for k, v in out.items()})
        return out

    def _check_realism(self, realism: Any, dt: float) -> tuple[Any, Any]:
        """(the realism keyword resolved, the plan of its kernel row: ``realism.family_plan``'s, or None for no
        effect at all: the ideal env)."""
        spec = rigs.resolve(realism, self.plant)
        if isinstance(spec, rigs.RigFamily):
            return spec, rigs.family_plan(spec, self.plant, dt)
        if spec is None or not rigs.check(spec, self.plant, dt).effects():
            return spec, None
        return spec, rigs.family_plan(rigs.RigFamily(spec, {}), self.plant, dt)

    def _check_timing(self, latency: float) -> None:
        """A latency (the env's plus the rig's largest) no longer than the episode, and a sensor delay of fewer
        samples than the episode has: anything longer never acts within an episode (and would size the command
        queue and the sensor ring beyond reason)."""
        total = latency + self._rig_latency
        if total > self.duration:
            raise ValueError(
                f"latency must be at most the episode's duration = {self.duration} s (the env's latency plus the "
                f"rig's largest), got {latency!r} + {self._rig_latency!r} = {total!r} s"
            )
        if self._rig_sensor_delay >= self.n_steps:
            raise ValueError(
                f"realism.sensor_delay must be fewer samples than the episode's {self.n_steps}, got "
                f"{self._rig_sensor_delay}"
            )

    @property
    def kernel_plan(self) -> Any:
        """The plan of the compiled step's rig rows (``realism.family_plan``): the rig's, or the ideal one."""
        if self.rig_plan is not None:
            return self.rig_plan
        return rigs.family_plan(rigs.RigFamily(rigs.IDEAL, {}), self.plant, self.dt)

    def _tabulate_fixed_reference(self, reference: ReferenceSpec) -> np.ndarray | None:
        """Validate the reference now; a callable or an array is tabulated once (it cannot depend on the seed)."""
        if isinstance(reference, Mapping):  # a mixture of named references, one drawn per reset
            names = tuple(reference)
            bad = [n for n in names if not isinstance(n, str) or n not in self.reference_names]
            if not names or bad:
                raise ValueError(
                    f"a reference mixture maps names to weights; unknown names {bad}; valid: "
                    f"{list(self.reference_names)}"
                )
            weights = np.array(
                [validation.real(f"reference weight of {n!r}", reference[n], nonneg=True) for n in names]
            )
            if weights.sum() <= 0:
                raise ValueError(f"a reference mixture needs a weight > 0, got {dict(reference)}")
            self._mixture = (names, weights / weights.sum())
            return None
        if isinstance(reference, str):
            if reference not in self.reference_names:
                raise ValueError(
                    f"unknown reference {reference!r}; valid names: {list(self.reference_names)}, "
                    "a {name: weight} mixture, a callable r(t), or an array of samples"
                )
            return None
        r = build_reference(reference, self._t, self.plant.references, np.random.default_rng(0), self._paths)
        self._check_reference_limits(r)
        return r

    def _check_reference_limits(self, r: np.ndarray) -> None:
        if np.any(np.abs(r) > self._r_limit):
            raise ValueError(
                f"the reference leaves the output limits +-{self._r_limit.tolist()} "
                f"(max |r| = {np.abs(r).max(axis=0).tolist()})"
            )

    # -- Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode. ``options={"initial_state": x0}`` sets the initial state exactly."""
        super().reset(seed=seed)
        x0, self.reference_name, r, params, self._dist = self.sample_episode(self.np_random, options)
        self._rig_dist = self._dist[None]
        if params is not self.params:
            self.params = params
            self._simulator, self._pieces = self._make_simulator(), {}
        self._ref = r
        self._x = x0
        self._k = 0
        self._done = False
        obs = self._start_rig()
        info = self._info(0.0, False, False)
        info["params"] = dataclasses.asdict(self.params)  # the true plant of this episode
        if self.disturbance_range:
            info["input_disturbance"] = self._dist.copy()  # this episode's drawn disturbance
        if self.rig_plan is not None:
            info["realism"] = dataclasses.asdict(self._rig.realism(0))  # the rig of this episode
        info["reference_name"] = self.reference_name
        if self.render_mode == "human":
            self.render()
        return obs, info

    def sample_episode(
        self, rng: np.random.Generator, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, str | None, np.ndarray, PlantParams, np.ndarray]:
        """What a reset draws from ``rng``, in this order: (initial state, reference name, flattened reference
        table, true params, input disturbance: ``input_disturbance`` plus, with ``disturbance_range``, one
        U(-1, 1) x range x u_max per input). The single env and its batch (``TrackingVectorEnv``, one generator per
        env) both call it, so a seed gives the same episode in both. Changes no state of the env."""
        x0 = self.initial_state_option(options)
        if x0 is None:
            noise = rng.uniform(-1.0, 1.0, self.task.nx)
            x0 = np.array(self.plant.nominal_state) + noise * self.initial_state_range
        reference, name = self.reference, self.reference_name
        if self._mixture is not None:
            names, probs = self._mixture
            reference = name = names[int(rng.choice(len(names), p=probs))]
        if self._fixed_ref is not None:
            r = self._fixed_ref
        else:
            r = build_reference(reference, self._t, self.plant.references, rng, self._paths)
            self._check_reference_limits(r)
        params = self.params if not self.randomize else self.nominal_params
        if self.randomize:  # the true plant, drawn last: a seed gives the same x0 and reference with or without
            factors = {k: rng.uniform(lo, hi) for k, (lo, hi) in self.randomize.items()}
            params = dataclasses.replace(
                self.nominal_params, **{k: f * getattr(self.nominal_params, k) for k, f in factors.items()}
            )
        dist = self.input_disturbance
        if self.disturbance_range:  # drawn after the params: a seed's episode is otherwise the same
            dist = dist + rng.uniform(-1.0, 1.0, self.task.nu) * self._dist_range
        return np.array(x0, dtype=np.float64), name, np.ascontiguousarray(r).reshape(-1), params, dist

    def initial_state_option(self, options: dict[str, Any] | None) -> np.ndarray | None:
        """The validated ``options["initial_state"]`` of a reset, or None (the reset draws it).

        Raises:
            ValueError: for an unknown option, or an initial state of the wrong size or outside the state limits.
        """
        options = dict(options or {})
        x0 = options.pop("initial_state", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; valid: ['initial_state']")
        if x0 is None:
            return None
        x0 = validation.vector("initial_state", x0, self.task.nx)
        if np.any(np.abs(x0) > self._x_limit):
            raise ValueError(f"initial_state {x0.tolist()} is outside the state limits +-{self._x_limit.tolist()}")
        return x0

    def step(self, action: np.ndarray):
        if self._done:
            raise gym.error.ResetNeeded(
                "the episode has ended (truncated after duration or terminated); call reset() before step()"
                if self._ref.size
                else "call reset() before step()"
            )
        u = np.asarray(action)
        if u.dtype.kind not in validation.REAL_KINDS:
            raise ValueError(
                f"action must hold real numbers (inputs {list(self.plant.input_names)}), got dtype "
                f"{u.dtype}: {action!r}"
            )
        if u.shape != self._u_shape:
            raise ValueError(
                f"action must have shape {self._u_shape} (inputs {list(self.plant.input_names)}), got shape {u.shape}"
            )
        u = u.astype(np.float64, copy=False)
        u_sat, finite, saturated = _saturate(u, self._u_max)
        if not finite:
            raise ValueError(f"action must be finite, got {u.tolist()}")
        if self._in_kernel:
            return self._step_on_rig(u)  # the step saturates it (and reports it)
        x = self._step_truth(u_sat)
        self._k += 1
        cost, diverged = _stage(x, u_sat, self._ref, self._k, self._out, self._output_w, self._input_w, self._x_limit)
        if diverged:
            x = np.clip(np.nan_to_num(x, nan=0.0), -self._x_limit, self._x_limit)
            cost, _ = _stage(x, u_sat, self._ref, self._k, self._out, self._output_w, self._input_w, self._x_limit)
        self._x = x
        truncated = self._k >= self.n_steps
        self._done = diverged or truncated
        obs = self._observe()
        info = self._info(cost, saturated, diverged)
        if self.render_mode == "human":
            self.render()
        return obs, -cost, diverged, truncated, info

    @property
    def held_input(self) -> np.ndarray:
        """The input the plant holds now: the last command applied (zero before the first is due)."""
        nu = self.task.nu
        return (self._rig.W[0, nu : 2 * nu] if self._in_kernel else self._hold).copy()

    @property
    def queued_inputs(self) -> int:
        """How many computed inputs wait for their latency to pass."""
        return int(self._rig.I[0, 1])

    def set_latency(self, latency: float) -> None:
        """The latency of the next action [s] (the harness's "measured" mode sets the act() time here); exact
        at any value, as the ``latency`` keyword."""
        latency = validation.real("latency", latency, nonneg=True)
        self._check_timing(latency)
        self.latency = latency
        self._rig.set_latency(self.latency)

    # -- one row of the compiled step (nmpc_gym.envs.step) ---------------------------------------------------------
    def _start_rig(self) -> np.ndarray:
        """The episode's rig (drawn after the episode's other draws), its noise, state and first measurement."""
        rig = self._rig
        rng = self.np_random
        rig.draw(0, rng)
        self._hold[:] = 0.0
        if not self._in_kernel:  # the plant of truth: the step's queue only, the measurement as below
            rig.I[0, 1] = 0
            return self._observe()
        if self._noisy:
            rig.Z[0, : self.task.nx] = rng.standard_normal(self.task.nx)
        self._rig_X[0] = self._x
        self._rig_P = self.params.to_array()[None]
        self._rig_ref = self._ref.reshape(1, -1)
        self._rig_draws = bool(rig.R[0, JIT] > 0.0 or rig.R[0, OVR] > 0.0)  # this rig draws per step
        rig.start(np.zeros(1, dtype=np.int64), self._rig_X)
        self._y_meas = rig.M[0, self._out].copy()
        return np.concatenate((rig.M[0], self._ref[: self._n_ref]))

    def _rig_step(self, u: np.ndarray, active: bool = True) -> tuple[np.ndarray, np.ndarray, float, bool, bool]:
        """One period on the rig: (observation, measured outputs, stage cost, saturated, diverged), fresh arrays."""
        rig = self._rig
        obs, flags = self._rig_out
        rig.I[0, 0] = self._k
        rig.step(self._rig_X, u.reshape(1, -1), self._rig_P, self._rig_ref, self._rig_dist, active=self._active[active],
                 obs=obs, flags=flags)  # fmt: skip
        f = flags[0]
        return obs[0].copy(), rig.M[0, self._out].copy(), float(f[0]), bool(f[1]), bool(f[2])

    def _step_on_rig(self, u: np.ndarray):
        rig = self._rig
        rng = self.np_random
        if self._rig_draws:
            rig.draw_step(0, rng)
        if self._noisy:
            rig.Z[0, : self.task.nx] = rng.standard_normal(self.task.nx)
        self._rig_X[0] = self._x
        obs, self._y_meas, cost, saturated, diverged = self._rig_step(u)
        self._x = self._rig_X[0].copy()
        self._k += 1
        truncated = self._k >= self.n_steps
        self._done = diverged or truncated
        info = self._info(cost, saturated, diverged)
        if self.render_mode == "human":
            self.render()
        return obs, -cost, diverged, truncated, info

    def _truth_pieces(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The current period's pieces for a plant of truth outside the kernels: (lengths [s], commands held), from
        the compiled step's queue (``rig.truth_pieces``: the latency split exactly where the kernel splits it)."""
        cap = self.task.substeps + self._rig.Q.shape[1] + 1
        if self._pieces_buffer[0].shape[0] < cap:
            self._pieces_buffer = (np.zeros(cap), np.zeros((cap, self.task.nu)))
        lengths, commands = self._pieces_buffer
        m = self._rig.pieces(u, self._k, self.task.substeps, self._h, self._hold, self._pieces_buffer)
        return lengths[:m], commands[:m]

    def _step_truth(self, u: np.ndarray) -> np.ndarray:
        """One period of the plant of truth: the pieces of ``_truth_pieces``, consecutive whole sub-steps with one
        command integrated together (the same RK4 steps)."""
        offset = self._dist if self._disturbed and self._k >= self._k_dist else None
        if self.latency == 0.0:  # the command applies at once (overtaking any queued): one period, as the pieces
            self._rig.I[0, 1] = 0
            self._hold[:] = u
            return self._simulator.step(self._x, u if offset is None else u + offset)
        lengths, commands = self._truth_pieces(u)
        x, h, j, m = self._x, self._h, 0, len(lengths)
        while j < m:
            n = 1
            if lengths[j] == h:
                while j + n < m and lengths[j + n] == h and np.array_equal(commands[j + n], commands[j]):
                    n += 1
            v = commands[j] if offset is None else commands[j] + offset
            x = self._advance(x, v, None if lengths[j] == h else float(lengths[j]), n)
            j += n
        return x

    def _advance(self, x: np.ndarray, u: np.ndarray, h: float | None, n: int = 1) -> np.ndarray:
        """n RK4 steps of the plant of truth of size h [s] (None: the sub-step, today's arithmetic exactly)
        with u held: its ``advance(x, u, h, n)`` when it has one, else a simulator of one step of h (cached)."""
        h = self._h if h is None else h
        simulator = self._simulator
        if hasattr(simulator, "advance"):
            return simulator.advance(x, u, h, n)
        piece = self._pieces.get(h)
        if piece is None:
            if len(self._pieces) >= 64:  # a measured latency gives new fractions every step
                self._pieces.clear()
            piece = self._pieces[h] = self._make_simulator(h, 1)
        for _ in range(n):
            x = piece.step(x, u)
        return x

    def _observe(self) -> np.ndarray:
        x = self._x
        if self._noisy:
            x = x + self.measurement_noise * self.np_random.standard_normal(self.task.nx)
            x = np.clip(x, -self._x_limit, self._x_limit)
        self._y_meas = x[self._out]
        k = self._k * self._ny
        return np.concatenate((x, self._ref[k : k + self._n_ref]))

    def _info(self, cost: float, saturated: bool, diverged: bool) -> dict[str, Any]:
        k = self._k * self._ny
        return {
            "state": self._x.copy(),
            "output": self._y_meas,
            "reference": self._ref[k : k + self._ny].copy(),
            "time": self._k * self.dt,
            "stage_cost": cost,
            "saturated": saturated,
            "diverged": diverged,
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human'")
            return None
        canvas = Canvas(extent=self.plant.canvas_extent(self.params))
        k = min(self._k, max(len(self._ref) // self._ny - 1, 0)) * self._ny
        r = self._ref[k : k + self._ny] if len(self._ref) else self._x[self._out]
        self.plant.draw(canvas, self._x, r, self.params)
        frame = canvas.image
        if self.render_mode == "human":
            if self._window is None:
                self._window = HumanWindow(frame.shape[0], self.metadata["render_fps"])
            self._window.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


def declared_sensing(
    spec: rigs.Realism | rigs.RigFamily | None, plant: Plant, dt: float, noise: np.ndarray, latency: float
) -> Sensing:
    """The env's ``task.sensing``: its rig's sensing and timing fields (a family's base rig: the lab's nominal values,
    never an episode's draw), the ``measurement_noise`` and the ``latency`` keyword added."""
    rig = spec.base if isinstance(spec, rigs.RigFamily) else spec
    if rig is None:
        rig = rigs.IDEAL
    n_pos = plant.nx - len(plant.velocity_index)
    counts = float(rig.encoder_counts)
    return Sensing(
        position_quantum=(2.0 * np.pi / counts,) * n_pos if counts > 0 else (),
        velocity=rig.velocity,
        velocity_cutoff=float(rig.velocity_cutoff),
        noise=tuple(float(v) for v in noise) if np.any(noise > 0) else (),
        latency=float(rig.latency) + latency,
        sensor_delay=int(rig.sensor_delay),
    )


def register_plant_env(env_id: str, plant: Plant) -> None:
    """Register ``TrackingEnv(plant, ...)`` under ``env_id`` for ``gym.make`` and its batch for ``gym.make_vec``
    (your own plant).

    The episode length is the env's own ``duration`` (no TimeLimit), as for the shipped envs.
    """
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a nmpc_gym.plants.Plant, got {plant!r}")
    if env_id in gym.registry:
        raise ValueError(f"{env_id!r} is already registered; choose another id")
    from nmpc_gym.envs.vector import TrackingVectorEnv

    single = functools.partial(TrackingEnv, plant)
    gym.register(
        id=env_id,
        entry_point=single,
        vector_entry_point=functools.partial(TrackingVectorEnv, single=single),
        max_episode_steps=None,
    )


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

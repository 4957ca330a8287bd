"""What a plant is: its parameter dataclass and one ``Plant`` definition that everything else reads.

A plant module holds, in one file, the frozen params dataclass, the compiled derivative
``deriv(x, u, p, out)`` (reading the params by name through ``Params.index()``) and a ``Plant``
instance with the rest: signal names and units, operating point, limits, reference shapes, PID gains,
RL feature scales, the default mismatch parameter, and its drawing. Envs, agents, the evaluation
harness, RL and tests ask the plant; see ``nmpc_gym/plants/pendulum.py`` for a complete example and
the README ("Adding your own plant").
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import pickle
import sys
from collections import namedtuple
from collections.abc import Callable, Mapping
from types import MappingProxyType
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from nmpc_gym import validation
from nmpc_gym.dynamics.integrators import specialise
from nmpc_gym.dynamics.model import Model
from nmpc_gym.references import ReferenceProfile


@dataclass(frozen=True)
class PlantParams:
    """Base of the plants' parameter dataclasses: real, finite fields in SI units.

    Subclasses declare float fields (with unit comments) and may list fields that must be positive
    (``POSITIVE``) or non-negative (``NONNEG``). A mismatched model is a value:
    ``dataclasses.replace(params, m=1.2)``.
    """

    POSITIVE: ClassVar[tuple[str, ...]] = ()
    NONNEG: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        cls = type(self).__name__
        names = {f.name for f in dataclasses.fields(self)}
        for f in dataclasses.fields(self):
            value = validation.real(
                f"{cls}.{f.name}", getattr(self, f.name), positive=f.name in self.POSITIVE, nonneg=f.name in self.NONNEG
            )
            object.__setattr__(self, f.name, value)  # np.float32(1) -> 1.0: one type for the kernels
        unknown = (set(self.POSITIVE) | set(self.NONNEG)) - names
        if unknown:
            raise TypeError(f"{cls}.POSITIVE/NONNEG name unknown fields {sorted(unknown)}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    @functools.cache
    def index(cls) -> Any:
        """Positions of the fields in ``to_array()``, by name: ``p[Params.index().m]`` in a kernel.

        Generated from the dataclass fields, so adding or reordering a field can never make a kernel
        read the wrong parameter (the kernel and the dataclass sit in one module, so its numba cache
        is rebuilt with it).
        """
        names = cls.field_names()
        return namedtuple(f"{cls.__name__}Index", names)(*range(len(names)))

    def to_array(self) -> np.ndarray:
        """The parameters packed as the float64 vector the compiled kernels read (field order)."""
        return np.array([getattr(self, name) for name in self.field_names()], dtype=np.float64)


def _plant_by_name(module: str, name: str) -> Plant:
    return getattr(importlib.import_module(module), name)


def _no_paths(params: Any) -> Mapping[str, Callable[[np.ndarray], np.ndarray]]:
    return {}


@dataclass(frozen=True, eq=False)
class Plant:
    """One plant, defined once.

    Attributes:
        name: short identifier (e.g. "pendulum").
        params_type: the params dataclass; ``params_type()`` is the nominal plant.
        deriv: the compiled continuous-time dynamics, ``numba.njit`` ``deriv(x, u, p, out)``.
        state_names, state_units, input_names, input_units: signal names and units.
        output_index: y = x[output_index] (the tracked outputs).
        velocity_index: per output, the state index of its time derivative (PID derivative term,
            disturbance estimate, analytic sensitivities).
        limit_fields: params fields holding the symmetric input limits |u_i| <= limit.
        nominal_state: initial state around which episodes start.
        initial_state_range: half-widths of the uniform initial-state distribution.
        state_limit: |x_i| beyond this is divergence (episode terminates).
        output_weights, input_weights: stage cost sum(Q (y - r)^2) + sum(R u^2); reward = -cost.
        references: shapes of the named references (the families "step", "sine", "irregular", "random"
            and their fixed members).
        pid_gains: default (kp, ki, kd), one value per output/input channel.
        rl_state_scale, rl_error_scale: RL feature scaling (state / scale, tracking error / scale).
        mismatch_field: the params field that "model mismatch" scales by default.
        substeps: default RK4 sub-steps per control period.
        description: one line for tables.
        paths: ``paths(params) -> {name: r(t)}``: extra named references (the arm's Cartesian paths).
        canvas_extent: ``canvas_extent(params) -> half-width`` of the drawing [world units].
        draw: ``draw(canvas, x, r, params)``: the plant at state x with reference r (``rendering.Canvas``).
        true_dynamics: ``true_dynamics(params, dt, substeps) -> object with step(x, u)``: the env's
            plant of truth; None: the compiled closed-form model (the arm uses Pinocchio). An optional
            ``advance(x, u, h)`` (one RK4 step of any size h) serves a latency's split sub-steps; without
            it the env builds ``true_dynamics(params, h, 1)`` once per step size.
        rest: ``rest(y) -> x``: the state at rest with output y; None: outputs y, every other state 0.
        symbolic: ``symbolic(x, u, p) -> [dx_i/dt]``: the same dynamics as CasADi expressions (x, u, p are
            casadi SX vectors, p in field order); needed by the full-NMPC agents ("nlmpc", "rti") and
            ``nmpc_gym.dynamics.symbolic``.
        horizons: the default prediction horizons [s] of the MPC agents on this plant, by agent name (the
            horizon study's recommendations, docs/horizons.md); ``agents.make`` converts them to periods of
            the env's dt. An agent not named here (every agent, on an own plant that gives none) takes its
            config's default horizon in periods of 0.01 s (``agents.default_horizon_s``).
        rig: the plant's rig record (``nmpc_gym.realism.RigSpec``: named rigs and the family its rig id draws
            from); None: the plant takes only the sensing and timing effects of ``realism=``.
        estimators: the state estimator each model-based agent takes by default on this plant when the task's
            sensing is not exact (``agents.observer``, ``estimator="auto"``), by agent name, chosen by measurement
            on the plant's rig family (docs/rig_ready.md); an agent not named here takes ``"kalman"``.
    """

    name: str
    params_type: type[PlantParams]
    deriv: Any
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    output_index: tuple[int, ...]
    velocity_index: tuple[int, ...]
    limit_fields: tuple[str, ...]
    nominal_state: tuple[float, ...]
    initial_state_range: tuple[float, ...]
    state_limit: tuple[float, ...]
    output_weights: tuple[float, ...]
    input_weights: tuple[float, ...]
    references: ReferenceProfile
    pid_gains: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
    rl_state_scale: tuple[float, ...]
    rl_error_scale: float
    mismatch_field: str
    draw: Callable[..., None]
    canvas_extent: Callable[[Any], float]
    substeps: int = 2
    description: str = ""
    paths: Callable[[Any], Mapping[str, Callable[[np.ndarray], np.ndarray]]] = field(default=_no_paths)
    true_dynamics: Callable[..., Any] | None = None
    rest: Callable[[np.ndarray], np.ndarray] | None = None
    symbolic: Callable[[Any, Any, Any], Any] | None = None
    horizons: Mapping[str, float] = field(default_factory=dict)
    rig: Any = None
    estimators: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.params_type, type) and issubclass(self.params_type, PlantParams)):
            raise ValueError(
                f"plant {self.name!r}: params_type must be a PlantParams subclass, got {self.params_type!r}"
            )
        if getattr(self.deriv, "py_func", None) is None:
            raise ValueError(f"plant {self.name!r}: deriv must be a numba.njit function, got {self.deriv!r}")
        nx, nu, ny = len(self.state_names), len(self.input_names), len(self.output_index)
        sizes = {
            "state_units": nx,
            "input_units": nu,
            "velocity_index": ny,
            "limit_fields": nu,
            "nominal_state": nx,
            "initial_state_range": nx,
            "state_limit": nx,
            "output_weights": ny,
            "input_weights": nu,
            "rl_state_scale": nx,
        }
        for attr, n in sizes.items():
            if len(getattr(self, attr)) != n:
                raise ValueError(f"plant {self.name!r}: {attr} needs {n} entries, got {getattr(self, attr)!r}")
        if ny != nu:
            raise ValueError(
                f"plant {self.name!r}: the DMC agents pair outputs and inputs, got {ny} outputs and {nu} inputs"
            )
        for attr in ("output_index", "velocity_index"):
            if any(not 0 <= i < nx for i in getattr(self, attr)):
                raise ValueError(f"plant {self.name!r}: {attr} {getattr(self, attr)} must index the {nx} states")
        fields = self.params_type.field_names()
        for attr in ("limit_fields", "mismatch_field"):
            names = getattr(self, attr)
            for f in (names,) if isinstance(names, str) else names:
                if f not in fields:
                    raise ValueError(
                        f"plant {self.name!r}: {attr} names {f!r}, not a field of "
                        f"{self.params_type.__name__} {list(fields)}"
                    )
        if len(self.pid_gains) != 3 or any(len(g) != nu for g in self.pid_gains):
            raise ValueError(f"plant {self.name!r}: pid_gains must be (kp, ki, kd) with {nu} values each")
        for attr, positive, nonneg in (
            ("nominal_state", False, False),
            ("initial_state_range", False, True),
            ("state_limit", True, False),
            ("output_weights", False, True),
            ("input_weights", False, True),
            ("rl_state_scale", True, False),
        ):
            object.__setattr__(
                self,
                attr,
                tuple(
                    validation.vector(
                        f"plant {self.name!r} {attr}",
                        getattr(self, attr),
                        len(getattr(self, attr)),
                        positive=positive,
                        nonneg=nonneg,
                    )
                ),
            )
        validation.real(f"plant {self.name!r} rl_error_scale", self.rl_error_scale, positive=True)
        for g in self.pid_gains:
            validation.vector(f"plant {self.name!r} pid_gains", g, nu, nonneg=True)
        ref = self.references
        if any(len(v) != ny for v in (ref.operating_point, ref.amplitude, ref.start, ref.step_size)):
            raise ValueError(
                f"plant {self.name!r}: references need {ny} values per output in operating_point, "
                "amplitude, start and step_size"
            )
        validation.integer(f"plant {self.name!r} substeps", self.substeps, minimum=1)
        if not isinstance(self.horizons, Mapping) or any(not isinstance(k, str) for k in self.horizons):
            raise ValueError(f"plant {self.name!r}: horizons must map agent names to seconds, got {self.horizons!r}")
        for agent, seconds in self.horizons.items():
            validation.real(f"plant {self.name!r} horizons[{agent!r}]", seconds, positive=True)
        object.__setattr__(self, "horizons", MappingProxyType(dict(self.horizons)))  # read-only, as the record

    def __reduce__(self) -> Any:
        """Pickled by reference to the module-level name that holds it (its lambdas and compiled ``deriv``
        cannot be pickled by value); a plant not bound to a module-level name cannot be pickled."""
        module = sys.modules.get(self.deriv.py_func.__module__)
        for name, value in vars(module).items() if module is not None else ():
            if value is self:
                return _plant_by_name, (self.deriv.py_func.__module__, name)
        raise pickle.PicklingError(
            f"plant {self.name!r} is not a module-level name of "
            f"{self.deriv.py_func.__module__}; define it at module level next to its deriv "
            "to pickle it (process pools, Ray)"
        )

    # -- sizes and names --------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @property
    def ny(self) -> int:
        return len(self.output_index)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(self.state_names[i] for i in self.output_index)

    @property
    def output_units(self) -> tuple[str, ...]:
        return tuple(self.state_units[i] for i in self.output_index)

    # -- derived facts ---------------------------------------------------------------------------
    @property
    def kernels(self) -> Any:
        """The compiled integrators for this plant's ``deriv`` (``integrators.specialise``)."""
        return specialise(self.deriv)

    def u_max(self, params: PlantParams) -> np.ndarray:
        """The symmetric input limits of ``params``."""
        return np.array([getattr(params, f) for f in self.limit_fields], dtype=np.float64)

    def make_model(self, params: PlantParams | None = None, dt: float = 0.01, substeps: int | None = None) -> Model:
        """A compiled prediction model of this plant (nominal params and sub-steps by default)."""
        return Model(
            self, self.params_type() if params is None else params, dt, self.substeps if substeps is None else substeps
        )

    def make_truth(self, params: PlantParams, dt: float, substeps: int) -> Any:
        """What an env integrates: ``true_dynamics`` if given, else the compiled model."""
        if self.true_dynamics is not None:
            return self.true_dynamics(params, dt, substeps)
        return Model(self, params, dt, substeps)

    def rest_state(self, y: np.ndarray) -> np.ndarray:
        """The state at rest with output y."""
        if self.rest is not None:
            return np.asarray(self.rest(y), dtype=np.float64)
        x = np.zeros(self.nx)
        x[list(self.output_index)] = y
        return x

    def scaled_params(self, params: PlantParams, factor: float, field_name: str | None = None) -> PlantParams:
        """``params`` with one field (default ``mismatch_field``) multiplied by ``factor``."""
        name = self.mismatch_field if field_name is None else field_name
        if name not in self.params_type.field_names():
            raise ValueError(
                f"unknown {self.params_type.__name__} field {name!r}; valid: {list(self.params_type.field_names())}"
            )
        return dataclasses.replace(params, **{name: factor * getattr(params, name)})

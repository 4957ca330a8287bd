"""Frozen, validated parameter dataclasses for the three plants (SI units).

Each dataclass knows which compiled kernel integrates it (``KIND``), its state and input names and
which states are measured outputs, so that an environment, a prediction model and an agent all read
these facts from one place. A mismatched model is a value: ``dataclasses.replace(params, m=1.2)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

KIND_PENDULUM = 0
KIND_VANDERPOL = 1
KIND_ARM = 2


def _check(cls_name: str, name: str, value: float, *, positive: bool = False, nonneg: bool = False) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{cls_name}.{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{cls_name}.{name} must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise ValueError(f"{cls_name}.{name} must be >= 0, got {value!r}")


@dataclass(frozen=True)
class PlantParams:
    """Common behaviour of plant parameter sets; subclasses define the fields."""

    KIND: ClassVar[int]
    STATE_NAMES: ClassVar[tuple[str, ...]]
    INPUT_NAMES: ClassVar[tuple[str, ...]]
    OUTPUT_INDEX: ClassVar[tuple[int, ...]]
    VELOCITY_INDEX: ClassVar[tuple[int, ...]]  # state index of each output's time derivative
    _POSITIVE: ClassVar[tuple[str, ...]] = ()
    _NONNEG: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _check(type(self).__name__, f.name, getattr(self, f.name),
                   positive=f.name in self._POSITIVE, nonneg=f.name in self._NONNEG)

    @property
    def nx(self) -> int:
        return len(self.STATE_NAMES)

    @property
    def nu(self) -> int:
        return len(self.INPUT_NAMES)

    @property
    def ny(self) -> int:
        return len(self.OUTPUT_INDEX)

    @property
    def u_max(self) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def to_array(self) -> np.ndarray:
        """The parameters packed as the float64 vector the compiled kernels read."""
        return np.array([float(getattr(self, f.name)) for f in dataclasses.fields(self)], dtype=np.float64)


@dataclass(frozen=True)
class PendulumParams(PlantParams):
    """Torque-driven pendulum, angle theta measured from upright (theta = 0 is the unstable top).

    m l^2 theta'' = u + m g l sin(theta) - b theta'
    """

    m: float = 1.0  # point mass at the tip [kg]
    l: float = 1.0  # rod length [m]
    b: float = 0.1  # viscous friction at the pivot [N m s / rad]
    g: float = 9.81  # gravity [m / s^2]
    u_limit: float = 20.0  # symmetric torque limit |u| <= u_limit [N m]

    KIND: ClassVar[int] = KIND_PENDULUM
    STATE_NAMES: ClassVar[tuple[str, ...]] = ("theta", "dtheta")
    INPUT_NAMES: ClassVar[tuple[str, ...]] = ("torque",)
    OUTPUT_INDEX: ClassVar[tuple[int, ...]] = (0,)
    VELOCITY_INDEX: ClassVar[tuple[int, ...]] = (1,)
    _POSITIVE: ClassVar[tuple[str, ...]] = ("m", "l", "u_limit")
    _NONNEG: ClassVar[tuple[str, ...]] = ("b", "g")

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.u_limit])


@dataclass(frozen=True)
class VanDerPolParams(PlantParams):
    """Forced Van der Pol oscillator: x'' - mu (1 - x^2) x' + x = u."""

    mu: float = 1.0  # nonlinear damping [-]; mu = 0 gives the linear harmonic oscillator
    u_limit: float = 10.0  # symmetric input limit |u| <= u_limit [-]

    KIND: ClassVar[int] = KIND_VANDERPOL
    STATE_NAMES: ClassVar[tuple[str, ...]] = ("x", "dx")
    INPUT_NAMES: ClassVar[tuple[str, ...]] = ("u",)
    OUTPUT_INDEX: ClassVar[tuple[int, ...]] = (0,)
    VELOCITY_INDEX: ClassVar[tuple[int, ...]] = (1,)
    _POSITIVE: ClassVar[tuple[str, ...]] = ("u_limit",)

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.u_limit])


@dataclass(frozen=True)
class ArmParams(PlantParams):
    """Planar 2-link arm moving in a vertical plane (gravity along -y).

    q1 is measured from the horizontal x axis, q2 relative to link 1. Each link's centre of mass lies
    on its axis at lc from its joint; I1, I2 are the links' inertias about their centres of mass.
    M(q) ddq + C(q, dq) dq + g(q) + b dq + fc tanh(dq / coulomb_eps) = tau.
    """

    m1: float = 1.0  # link masses [kg]
    m2: float = 1.0
    l1: float = 1.0  # link lengths [m]
    l2: float = 1.0
    lc1: float = 0.5  # joint-to-centre-of-mass distances [m]
    lc2: float = 0.5
    I1: float = 0.1  # inertias about the centres of mass, axis normal to the plane [kg m^2]
    I2: float = 0.1
    g: float = 9.81  # gravity [m / s^2]
    b1: float = 0.1  # viscous joint friction [N m s / rad]
    b2: float = 0.1
    fc1: float = 0.1  # Coulomb joint friction amplitude [N m], smoothed by tanh
    fc2: float = 0.1
    coulomb_eps: float = 0.05  # velocity scale of the tanh smoothing [rad / s]
    u_limit1: float = 60.0  # joint torque limits |tau_i| <= u_limit_i [N m]
    u_limit2: float = 60.0

    KIND: ClassVar[int] = KIND_ARM
    STATE_NAMES: ClassVar[tuple[str, ...]] = ("q1", "q2", "dq1", "dq2")
    INPUT_NAMES: ClassVar[tuple[str, ...]] = ("tau1", "tau2")
    OUTPUT_INDEX: ClassVar[tuple[int, ...]] = (0, 1)
    VELOCITY_INDEX: ClassVar[tuple[int, ...]] = (2, 3)
    _POSITIVE: ClassVar[tuple[str, ...]] = ("m1", "m2", "l1", "l2", "I1", "I2", "coulomb_eps",
                                            "u_limit1", "u_limit2")
    _NONNEG: ClassVar[tuple[str, ...]] = ("lc1", "lc2", "g", "b1", "b2", "fc1", "fc2")

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.u_limit1, self.u_limit2])

    @property
    def inertial(self) -> dict[str, float]:
        """The fields a URDF determines (masses, lengths, centres of mass, inertias)."""
        keys = ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2")
        return {k: getattr(self, k) for k in keys}

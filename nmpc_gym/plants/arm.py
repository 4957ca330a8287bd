"""The planar 2-link vertical arm: params, closed-form dynamics, kinematics, paths and its plant definition.

The plant of truth is Pinocchio (``nmpc_gym.plants.arm_pinocchio.PinocchioArm``: ``pin.aba`` plus our
friction); the closed form M(q), C(q, dq), g(q) below is the fast prediction model of the MPC agents,
cross-checked against Pinocchio in the tests.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from numba import njit

from nmpc_gym.plants.arm_pinocchio import PinocchioArm, inertial_from_urdf
from nmpc_gym.plants.base import Plant, PlantParams
from nmpc_gym.realism import Realism, RigSpec
from nmpc_gym.references import ReferenceProfile


@dataclass(frozen=True)
class ArmParams(PlantParams):
    """Planar 2-link arm moving in a vertical plane (gravity along -y).

    q1 is measured from the horizontal x axis, q2 relative to link 1. Each link's centre of mass lies
    on its axis at lc from its joint; I1, I2 are the links' inertias about their centres of mass; J1, J2 are
    the reflected rotor (motor) inertias of the joints (the armature), added to the diagonal of M only:
    (M(q) + diag(J1, J2)) ddq + C(q, dq) dq + g(q) + b dq + fc tanh(dq / coulomb_eps) = tau.
    J1 = J2 = 0 (the default) is the ideal arm, bit for bit; an identified model of a rig with the armature
    effect (``Realism.armature``) sets them to the rig's values.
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
    J1: float = 0.0  # reflected rotor inertias (armature), added to M11 and M22 [kg m^2]; last: to_array() layout
    J2: float = 0.0

    POSITIVE: ClassVar[tuple[str, ...]] = ("m1", "m2", "l1", "l2", "I1", "I2", "coulomb_eps", "u_limit1", "u_limit2")
    NONNEG: ClassVar[tuple[str, ...]] = ("lc1", "lc2", "g", "b1", "b2", "fc1", "fc2", "J1", "J2")


A = ArmParams.index()


@njit(cache=True, nogil=True)
def arm_mcg(q, dq, p):
    """M(q) (with the armature: + diag(J1, J2)), C(q, dq) (so that the Coriolis/centrifugal torque is C @ dq) and
    g(q) of the 2-link arm."""
    m1, m2, l1, lc1, lc2, I1, I2, g = p[A.m1], p[A.m2], p[A.l1], p[A.lc1], p[A.lc2], p[A.I1], p[A.I2], p[A.g]
    a = I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2)
    b = m2 * l1 * lc2
    d = I2 + m2 * lc2 * lc2
    c2 = np.cos(q[1])
    s2 = np.sin(q[1])
    M = np.empty((2, 2))
    M[0, 0] = (a + 2.0 * b * c2) + p[A.J1]
    M[0, 1] = d + b * c2
    M[1, 0] = d + b * c2
    M[1, 1] = d + p[A.J2]
    C = np.empty((2, 2))
    C[0, 0] = -b * s2 * dq[1]
    C[0, 1] = -b * s2 * (dq[0] + dq[1])
    C[1, 0] = b * s2 * dq[0]
    C[1, 1] = 0.0
    G = np.empty(2)
    c12 = np.cos(q[0] + q[1])
    G[0] = (m1 * lc1 + m2 * l1) * g * np.cos(q[0]) + m2 * lc2 * g * c12
    G[1] = m2 * lc2 * g * c12
    return M, C, G


@njit(cache=True, nogil=True)
def arm_deriv(x, u, p, out):
    """dx/dt of x = (q1, q2, dq1, dq2): ddq = (M + diag(J))^-1 (tau - C dq - g - b dq - fc tanh(dq / eps)), closed
    form (J1 is added to M11 and J2 to M22 only; with J = 0 the sums are exact, so the ideal arm is unchanged)."""
    m1, m2, l1, lc1, lc2, I1, I2, g = p[A.m1], p[A.m2], p[A.l1], p[A.lc1], p[A.lc2], p[A.I1], p[A.I2], p[A.g]
    q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
    bb = m2 * l1 * lc2
    d = I2 + m2 * lc2 * lc2
    c2 = np.cos(q2)
    s2 = np.sin(q2)
    m11 = (I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2) + 2.0 * bb * c2) + p[A.J1]
    m12 = d + bb * c2
    m22 = d + p[A.J2]
    c12 = np.cos(q1 + q2)
    g2 = m2 * lc2 * g * c12
    g1 = (m1 * lc1 + m2 * l1) * g * np.cos(q1) + g2
    eps = p[A.coulomb_eps]
    rhs0 = u[0] + bb * s2 * v2 * (2.0 * v1 + v2) - g1 - p[A.b1] * v1 - p[A.fc1] * np.tanh(v1 / eps)
    rhs1 = u[1] - bb * s2 * v1 * v1 - g2 - p[A.b2] * v2 - p[A.fc2] * np.tanh(v2 / eps)
    det = m11 * m22 - m12 * m12
    out[0] = v1
    out[1] = v2
    out[2] = (m22 * rhs0 - m12 * rhs1) / det
    out[3] = (m11 * rhs1 - m12 * rhs0) / det


def arm_symbolic(x, u, p):
    """dx/dt as CasADi expressions: the closed form of ``arm_deriv`` (M, C, g and our friction), since the
    PyPI ``pin`` has no pinocchio.casadi; tested against Pinocchio's aba."""
    import casadi as ca

    m1, m2, l1, lc1, lc2, I1, I2, g = p[A.m1], p[A.m2], p[A.l1], p[A.lc1], p[A.lc2], p[A.I1], p[A.I2], p[A.g]
    q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
    bb = m2 * l1 * lc2
    d = I2 + m2 * lc2 * lc2
    m11 = (I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2) + 2.0 * bb * ca.cos(q2)) + p[A.J1]
    m12 = d + bb * ca.cos(q2)
    m22 = d + p[A.J2]
    g2 = m2 * lc2 * g * ca.cos(q1 + q2)
    g1 = (m1 * lc1 + m2 * l1) * g * ca.cos(q1) + g2
    eps = p[A.coulomb_eps]
    rhs0 = u[0] + bb * ca.sin(q2) * v2 * (2.0 * v1 + v2) - g1 - p[A.b1] * v1 - p[A.fc1] * ca.tanh(v1 / eps)
    rhs1 = u[1] - bb * ca.sin(q2) * v1 * v1 - g2 - p[A.b2] * v2 - p[A.fc2] * ca.tanh(v2 / eps)
    det = m11 * m22 - m12 * m12
    return [v1, v2, (m22 * rhs0 - m12 * rhs1) / det, (m11 * rhs1 - m12 * rhs0) / det]


def arm_params_from_urdf(urdf: str | Path, **overrides: float) -> ArmParams:
    """ArmParams whose inertial fields are read from a planar 2-DoF URDF (see ``inertial_from_urdf``).

    Friction, torque limits and g, which a URDF does not carry for us, come from ``overrides`` or the
    ArmParams defaults.
    """
    values = inertial_from_urdf(urdf)
    valid = ArmParams.field_names()
    unknown = set(overrides) - set(valid)
    if unknown:
        raise ValueError(f"unknown ArmParams fields {sorted(unknown)}; valid: {list(valid)}")
    values.update(overrides)
    return ArmParams(**values)


def forward_kinematics(q: np.ndarray, params: ArmParams) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and end-effector positions (x, y) for joint angles q; q may be (2,) or (T, 2)."""
    q = np.asarray(q, float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    elbow = np.stack([params.l1 * np.cos(q1), params.l1 * np.sin(q1)], axis=-1)
    ee = elbow + np.stack([params.l2 * np.cos(q12), params.l2 * np.sin(q12)], axis=-1)
    return elbow, ee


def inverse_kinematics(p: np.ndarray, params: ArmParams, elbow_sign: float = 1.0) -> np.ndarray:
    """Joint angles (T, 2) reaching the end-effector points ``p`` (T, 2); q1 is unwrapped over T.

    Raises:
        ValueError: if a point is out of reach.
    """
    p = np.atleast_2d(np.asarray(p, float))
    l1, l2 = params.l1, params.l2
    c2 = (np.sum(p**2, axis=1) - l1**2 - l2**2) / (2 * l1 * l2)
    if np.any(np.abs(c2) > 1.0):
        k = int(np.argmax(np.abs(c2)))
        raise ValueError(f"end-effector point {p[k].tolist()} is out of reach of links {l1} and {l2} m")
    q2 = elbow_sign * np.arccos(np.clip(c2, -1.0, 1.0))
    q1 = np.arctan2(p[:, 1], p[:, 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return np.stack([np.unwrap(q1), q2], axis=1)


PATH_PERIOD = 4.0  # period of the Cartesian paths [s]
PATH_SIZE = 0.2  # circle radius / figure-8 half-width [m] for the default 1 m links (scales with l1 + l2)
PATH_CENTRE_Q = (-np.pi / 2 + 0.3, 1.2)  # joint angles whose end-effector point centres the paths
PATH_NAMES = ("circle", "figure8")


def path_points(name: str, t: np.ndarray, params: ArmParams) -> np.ndarray:
    """End-effector points (T, 2) of the "circle" or "figure8" path at times t."""
    _, centre = forward_kinematics(np.array(PATH_CENTRE_Q), params)
    a = PATH_SIZE * (params.l1 + params.l2) / 2.0
    w = 2 * np.pi / PATH_PERIOD * np.asarray(t, float)
    if name == "circle":
        d = np.stack([np.cos(w), np.sin(w)], axis=1)
    elif name == "figure8":
        d = np.stack([np.sin(w), np.sin(w) * np.cos(w)], axis=1)
    else:
        raise ValueError(f"unknown path {name!r}; valid: {list(PATH_NAMES)}")
    return centre + a * d


def _paths(params: ArmParams) -> Mapping[str, Callable[[np.ndarray], np.ndarray]]:
    """The Cartesian paths as joint references (inverse kinematics, elbow q2 > 0)."""
    return {name: functools.partial(_path_reference, name, params) for name in PATH_NAMES}


def _path_reference(name: str, params: ArmParams, t: np.ndarray) -> np.ndarray:
    """The joint reference of the Cartesian path ``name`` at times ``t``."""
    return inverse_kinematics(path_points(name, t, params), params)


def _draw(canvas, x, r, params: ArmParams) -> None:
    w = 0.04 * (params.l1 + params.l2)
    for q, color, width in ((r, (170, 210, 250), 0.6 * w), (x[:2], (40, 60, 90), w)):
        elbow, ee = forward_kinematics(q, params)
        canvas.line((0, 0), elbow, width, color)
        canvas.line(elbow, ee, width, color)
    canvas.circle((0, 0), w, (0, 0, 0))
    _, ee = forward_kinematics(x[:2], params)
    canvas.circle(ee, w, (200, 60, 40))


def pinocchio_arm(params: ArmParams, dt: float, substeps: int, urdf: str | Path | None = None) -> PinocchioArm:
    """The arm's plant of truth (Pinocchio), from a generated URDF or the user's ``urdf``."""
    return PinocchioArm(params, dt, substeps, urdf=urdf)


HANGING = (-np.pi / 2, 0.0)

# The arm's rig (nmpc_gym.realism): a 1 m / 1 kg arm with |tau| <= 60 N m at 10 ms, joint 1 then joint 2; every
# range and its source is on docs/rig_sources.md. lab: one mid-severity rig; ranges: drawn per episode (log-uniform
# where they span a decade); flexible: the geared variant (strain-wave stiffness, damping ratio 0.05 on the motor
# inertia, 5 mrad of backlash). The joint-side velocity is the backward difference at 100 Hz low-passed at 5-20 Hz;
# a 12-bit DAC is assumed (inferred: no source gives the arm's).
ARM_LAB = Realism(
    torque_gain=1.0, actuator_lag=0.3e-3, input_resolution=1 / 2048, no_load_speed=8.0, coulomb=(2.0, 1.0),
    static_ratio=1.2, stribeck_velocity=0.1, viscous=(1.0, 0.3), armature=(0.3, 0.15), encoder_counts=4096,
    velocity="difference", velocity_cutoff=10.0, latency=3e-3, jitter=0.05e-3, overrun_probability=1e-3,
)  # fmt: skip
ARM_RIG = RigSpec(
    lab=ARM_LAB,
    harsh=dataclasses.replace(
        ARM_LAB,
        torque_gain=0.88,
        actuator_lag=2e-3,
        dead_zone=0.03,
        no_load_speed=4.0,
        coulomb=(6.0, 3.0),
        static_ratio=1.5,
        viscous=(3.0, 1.0),
        armature=(1.0, 0.5),
        encoder_counts=2048,
        velocity_cutoff=5.0,
        latency=15e-3,
        sensor_delay=1,
        jitter=0.5e-3,
        overrun_probability=1e-2,
    ),  # fmt: skip
    flexible=dataclasses.replace(ARM_LAB, stiffness=(1.5e4, 8e3), joint_damping=(6.7, 3.5), backlash=(5e-3, 5e-3)),
    ranges={
        "torque_gain": (0.88, 1.12),
        "actuator_lag": (0.05e-3, 2e-3),
        "dead_zone": (0.0, 0.05),
        "no_load_speed": (4.0, 12.0),
        "coulomb": ((0.5, 6.0), (0.3, 3.0)),
        "static_ratio": (1.0, 1.5),
        "stribeck_velocity": (0.02, 2.0),
        "viscous": ((0.1, 10.0), (0.05, 3.0)),
        "armature": ((0.1, 1.0), (0.05, 0.5)),
        "encoder_counts": (2048, 8192),
        "velocity_cutoff": (5.0, 20.0),
        "latency": (1e-3, 15e-3),
        "sensor_delay": (0, 1),
        "jitter": (0.01e-3, 0.5e-3),
        "overrun_probability": (0.0, 1e-2),
    },  # fmt: skip
    log=("actuator_lag", "coulomb", "stribeck_velocity", "viscous", "armature", "latency", "jitter"),
    sources={
        "armature": "Franka 0.21-0.61, eRob80 0.33-1.1 kg m^2 (reflected rotor inertia), scaled",
        "torque_gain": "Quanser SRV02 torque constant +-12 %; Tan et al. 2018 motor strength 80-120 %",
        "actuator_lag": "current loop at 1/18-1/6 of the PWM period (TI); upper end inferred",
        "no_load_speed": "SRV02 about 9 rad/s; Franka about 2.2 rad/s",
        "dead_zone": "Quanser QUBE 0.65 V of 10 V (6.5 %)",
        "coulomb": "CICESE arm 7.2 / 1.7 N m, Franka 0.3-1.3, eRob80 3.5-5.6; 1-10 % of peak torque",
        "static_ratio": "CICESE 1.23 / 1.08",
        "stribeck_velocity": "eRob80 0.35 / 2.0 rad/s",
        "viscous": "CICESE 2.3 / 0.18, eRob80 1.2-9.7 N m s/rad",
        "encoder_counts": "QUBE 2048, SRV02 4096 / 8192 counts/rev",
        "velocity_cutoff": "backward difference at 100 Hz and a 5-20 Hz low-pass (lab practice)",
        "latency": "Tan et al. 0-40 ms, micro-ROS <= 2 ms, CAN about 3 ms",
        "sensor_delay": "0-1 step (Menlo)",
        "jitter": "real-time loops < 50 us, non-real-time ms-level",
        "overrun_probability": "ros2_control #808, Shadow, PR2",
        "stiffness": "Harmonic Drive K1 0.47e4-6.7e4 N m/rad (secondhand)",
        "backlash": "strain wave < 0.3 mrad, precision planetary 2.6-8.7, spur 9-35 mrad",
    },
)

ARM = Plant(
    name="arm",
    description="planar 2-link vertical arm, Pinocchio model, viscous + Coulomb friction",
    params_type=ArmParams,
    deriv=arm_deriv,
    state_names=("q1", "q2", "dq1", "dq2"),
    state_units=("rad", "rad", "rad/s", "rad/s"),
    input_names=("tau1", "tau2"),
    input_units=("N m", "N m"),
    output_index=(0, 1),
    velocity_index=(2, 3),
    limit_fields=("u_limit1", "u_limit2"),
    nominal_state=HANGING + (0.0, 0.0),
    initial_state_range=(0.05, 0.05, 0.05, 0.05),
    state_limit=(50.0, 50.0, 200.0, 200.0),
    output_weights=(1.0, 1.0),
    input_weights=(1e-4, 1e-4),
    references=ReferenceProfile(operating_point=HANGING, amplitude=(0.8, 0.6), start=HANGING, step_size=(0.8, 0.6)),
    pid_gains=((200.0, 30.0), (200.0, 30.0), (30.0, 3.0)),  # joint 2's small inertia needs kd2 = 3 (section 5)
    rl_state_scale=(1.0, 1.0, 5.0, 5.0),
    rl_error_scale=0.5,
    mismatch_field="m2",
    paths=_paths,
    canvas_extent=lambda params: 1.15 * (params.l1 + params.l2),
    draw=_draw,
    true_dynamics=pinocchio_arm,
    symbolic=arm_symbolic,
    # the horizon study's choices (docs/horizons.md, recommended horizons) [s]; nlmpc, studied on Van der Pol only,
    # solves rti's problem to convergence and takes rti's horizon
    horizons={"nmpc": 0.1, "snmpc": 0.1, "pidnmpc": 0.2, "gnmpc": 0.2, "rti": 0.2, "nlmpc": 0.2},
    rig=ARM_RIG,
)

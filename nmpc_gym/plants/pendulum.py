"""The torque-driven inverted pendulum: params, compiled dynamics and its plant definition."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from nmpc_gym.plants.base import Plant, PlantParams
from nmpc_gym.realism import Realism, RigSpec
from nmpc_gym.references import ReferenceProfile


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

    POSITIVE: ClassVar[tuple[str, ...]] = ("m", "l", "u_limit")
    NONNEG: ClassVar[tuple[str, ...]] = ("b", "g")


P = PendulumParams.index()


@njit(cache=True, nogil=True)
def pendulum_deriv(x, u, p, out):
    """dx/dt of x = (theta, dtheta)."""
    m, l, b, g = p[P.m], p[P.l], p[P.b], p[P.g]
    out[0] = x[1]
    out[1] = (u[0] + m * g * l * np.sin(x[0]) - b * x[1]) / (m * l * l)


def pendulum_symbolic(x, u, p):
    """dx/dt as CasADi expressions (same equations as ``pendulum_deriv``)."""
    import casadi as ca

    m, l, b, g = p[P.m], p[P.l], p[P.b], p[P.g]
    return [x[1], (u[0] + m * g * l * ca.sin(x[0]) - b * x[1]) / (m * l * l)]


def _draw(canvas, x, r, params: PendulumParams) -> None:
    l = params.l
    canvas.line((0, 0), (l * np.sin(r[0]), l * np.cos(r[0])), 0.04 * l, (170, 210, 250))
    tip = (l * np.sin(x[0]), l * np.cos(x[0]))
    canvas.line((0, 0), tip, 0.06 * l, (40, 60, 90))
    canvas.circle(tip, 0.08 * l, (200, 60, 40))
    canvas.circle((0, 0), 0.04 * l, (0, 0, 0))


# The pendulum's rig (nmpc_gym.realism): a Quanser-like pendulum, 1 m, 1 kg, |u| <= 20 N m at 10 ms; every range
# and its source is on docs/rig_sources.md. Friction is what the model (b = 0.1) lacks: extra viscous 0-0.2 (a
# total of 0.1-0.3 N m s/rad) and Coulomb 0-0.2 N m; latency 2-20 ms (the lab rigs' loop latencies, not scaled by
# the pendulum's slower pole); the actuator lag, Stribeck curve, DAC and jitter as the arm's.
PENDULUM_LAB = Realism(
    actuator_lag=0.3e-3, input_resolution=1 / 2048, dead_zone=0.02, no_load_speed=15.0, coulomb=0.05,
    static_ratio=1.2, stribeck_velocity=0.1, viscous=0.1, encoder_counts=2048, velocity="difference",
    velocity_cutoff=10.0, latency=10e-3, jitter=0.05e-3, overrun_probability=1e-3,
)  # fmt: skip
PENDULUM_RIG = RigSpec(
    lab=PENDULUM_LAB,
    harsh=dataclasses.replace(
        PENDULUM_LAB,
        torque_gain=0.88,
        actuator_lag=2e-3,
        dead_zone=0.065,
        no_load_speed=5.0,
        coulomb=0.2,
        static_ratio=1.5,
        viscous=0.2,
        velocity_cutoff=5.0,
        latency=20e-3,
        sensor_delay=1,
        jitter=0.5e-3,
        overrun_probability=1e-2,
    ),  # fmt: skip
    flexible=dataclasses.replace(PENDULUM_LAB, armature=0.05, stiffness=5e3, joint_damping=1.6, backlash=5e-3),
    ranges={
        "torque_gain": (0.88, 1.12),
        "actuator_lag": (0.05e-3, 2e-3),
        "dead_zone": (0.0, 0.065),
        "no_load_speed": (5.0, 20.0),
        "coulomb": (0.0, 0.2),
        "static_ratio": (1.0, 1.5),
        "stribeck_velocity": (0.02, 2.0),
        "viscous": (0.0, 0.2),
        "encoder_counts": (2048, 4096),
        "velocity_cutoff": (5.0, 20.0),
        "latency": (2e-3, 20e-3),
        "sensor_delay": (0, 1),
        "jitter": (0.01e-3, 0.5e-3),
        "overrun_probability": (0.0, 1e-2),
    },  # fmt: skip
    log=("actuator_lag", "stribeck_velocity", "latency", "jitter"),
    sources={
        "encoder_counts": "Quanser QUBE 2048, SRV02 4096 counts/rev",
        "viscous": "Quanser damping ratio about 0.037",
        "coulomb": "cart-pendulum 0.6 % of m g l; up to 2 % inferred",
        "torque_gain": "SRV02 +-12 %",
        "dead_zone": "QUBE 0.65 V of 10 V",
        "no_load_speed": "SRV02 about 9 rad/s",
        "latency": "2-20 ms (loop latencies of lab rigs)",
    },
)

PENDULUM = Plant(
    name="pendulum",
    description="torque-driven pendulum about upright, viscous friction",
    params_type=PendulumParams,
    deriv=pendulum_deriv,
    state_names=("theta", "dtheta"),
    state_units=("rad", "rad/s"),
    input_names=("torque",),
    input_units=("N m",),
    output_index=(0,),
    velocity_index=(1,),
    limit_fields=("u_limit",),
    nominal_state=(0.0, 0.0),
    initial_state_range=(0.05, 0.05),
    state_limit=(8 * np.pi, 100.0),
    output_weights=(1.0,),
    input_weights=(1e-4,),
    references=ReferenceProfile(operating_point=(0.0,), amplitude=(0.5,), start=(0.0,), step_size=(0.5,)),
    pid_gains=((60.0,), (60.0,), (12.0,)),  # reconstruction section 7.3
    rl_state_scale=(1.0, 5.0),
    rl_error_scale=0.5,
    mismatch_field="m",
    canvas_extent=lambda params: 1.3 * params.l,
    draw=_draw,
    symbolic=pendulum_symbolic,
    # the horizon study's choices (docs/horizons.md, recommended horizons) [s]; nlmpc, studied on Van der Pol only,
    # solves rti's problem to convergence and takes rti's horizon
    horizons={"nmpc": 0.2, "snmpc": 0.1, "pidnmpc": 0.2, "gnmpc": 0.2, "rti": 0.2, "nlmpc": 0.2},
    rig=PENDULUM_RIG,
)

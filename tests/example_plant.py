"""A plant defined outside the package: a mass on a hardening (cubic) spring with viscous damping.

    m x'' = u - c x' - k x - k3 x^3

This one file is all it takes (see docs/own_plant.md); tests/test_own_plant.py registers
it and runs the agents and the evaluation harness on it.
"""

from dataclasses import dataclass
from typing import ClassVar

from numba import njit

from nmpc_gym.plants import Plant, PlantParams
from nmpc_gym.references import ReferenceProfile


@dataclass(frozen=True)
class SpringParams(PlantParams):
    m: float = 1.0  # mass [kg]
    c: float = 0.5  # viscous damping [N s/m]
    k: float = 2.0  # linear stiffness [N/m]
    k3: float = 5.0  # cubic stiffness [N/m^3]
    u_limit: float = 20.0  # force limit [N]

    POSITIVE: ClassVar[tuple[str, ...]] = ("m", "u_limit")
    NONNEG: ClassVar[tuple[str, ...]] = ("c", "k", "k3")


S = SpringParams.index()


@njit(cache=True)
def spring_deriv(x, u, p, out):
    out[0] = x[1]
    out[1] = (u[0] - p[S.c] * x[1] - p[S.k] * x[0] - p[S.k3] * x[0] ** 3) / p[S.m]


def draw_spring(canvas, x, r, params):
    canvas.line((-1.5, 0.0), (float(x[0]), 0.0), 0.05, (120, 120, 120))  # the spring
    canvas.line((r[0], -0.3), (r[0], 0.3), 0.04, (170, 210, 250))  # the reference
    canvas.circle((float(x[0]), 0.0), 0.15, (200, 60, 40))  # the mass


SPRING = Plant(
    name="cubic_spring",
    params_type=SpringParams,
    deriv=spring_deriv,
    state_names=("x", "dx"),
    state_units=("m", "m/s"),
    input_names=("force",),
    input_units=("N",),
    output_index=(0,),
    velocity_index=(1,),
    limit_fields=("u_limit",),
    nominal_state=(0.0, 0.0),
    initial_state_range=(0.02, 0.02),
    state_limit=(10.0, 100.0),
    output_weights=(1.0,),
    input_weights=(1e-4,),
    references=ReferenceProfile(operating_point=(0.0,), amplitude=(0.5,), start=(0.0,), step_size=(0.5,)),
    pid_gains=((75.0,), (125.0,), (15.0,)),  # pole placement (s + 5)^3 on m s^3 + kd s^2 + kp s + ki
    rl_state_scale=(1.0, 5.0),
    rl_error_scale=0.5,
    mismatch_field="k3",
    canvas_extent=lambda params: 2.0,
    draw=draw_spring,
)

"""The forced Van der Pol oscillator: params, compiled dynamics and its plant definition."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from nmpc_gym.plants.base import Plant, PlantParams
from nmpc_gym.references import ReferenceProfile


@dataclass(frozen=True)
class VanDerPolParams(PlantParams):
    """Forced Van der Pol oscillator: x'' - mu (1 - x^2) x' + k x = u (the classic form has k = 1)."""

    mu: float = 1.0  # nonlinear damping [-]; mu = 0 gives the linear harmonic oscillator
    u_limit: float = 10.0  # symmetric input limit |u| <= u_limit [-]
    k: float = 1.0  # stiffness of the linear restoring term [-]; the input holding x at rest is k x

    POSITIVE: ClassVar[tuple[str, ...]] = ("u_limit",)


V = VanDerPolParams.index()


@njit(cache=True, nogil=True)
def vanderpol_deriv(x, u, p, out):
    """dx/dt of x = (x, dx)."""
    out[0] = x[1]
    out[1] = p[V.mu] * (1.0 - x[0] * x[0]) * x[1] - p[V.k] * x[0] + u[0]


def vanderpol_symbolic(x, u, p):
    """dx/dt as CasADi expressions (same equations as ``vanderpol_deriv``)."""
    return [x[1], p[V.mu] * (1.0 - x[0] * x[0]) * x[1] - p[V.k] * x[0] + u[0]]


def _draw(canvas, x, r, params: VanDerPolParams) -> None:
    canvas.line((-2.8, 0), (2.8, 0), 0.03, (120, 120, 120))
    canvas.line((r[0], -0.5), (r[0], 0.5), 0.05, (170, 210, 250))
    canvas.circle((float(np.clip(x[0], -2.9, 2.9)), 0.0), 0.2, (200, 60, 40))
    canvas.line((0, 0), (0, 0.8 * np.tanh(x[1] / 3.0)), 0.06, (40, 60, 90))


VANDERPOL = Plant(
    name="vanderpol",
    description="forced Van der Pol, x'' - mu (1 - x^2) x' + k x = u",
    params_type=VanDerPolParams,
    deriv=vanderpol_deriv,
    state_names=("x", "dx"),
    state_units=("-", "1/s"),
    input_names=("u",),
    input_units=("-",),
    output_index=(0,),
    velocity_index=(1,),
    limit_fields=("u_limit",),
    nominal_state=(0.5, 0.0),
    initial_state_range=(0.1, 0.1),
    state_limit=(20.0, 200.0),
    output_weights=(1.0,),
    input_weights=(1e-3,),
    references=ReferenceProfile(operating_point=(0.0,), amplitude=(1.0,), start=(0.5,), step_size=(0.5,)),
    pid_gains=((40.0,), (40.0,), (10.0,)),
    rl_state_scale=(1.0, 5.0),
    rl_error_scale=0.5,
    mismatch_field="mu",  # the reconstruction's choice; note mu cannot cause a static offset (k can)
    canvas_extent=lambda params: 3.0,
    draw=_draw,
    symbolic=vanderpol_symbolic,
    # the horizon study's choices (docs/horizons.md, recommended horizons) [s]; PIDnMPC: no horizon holds on this
    # plant, with the fixed model or adaptive=True, so it keeps its config's 0.5 s (the scheme's measured limit)
    horizons={"nmpc": 0.5, "snmpc": 0.5, "gnmpc": 0.75, "rti": 0.75, "nlmpc": 0.75},
)

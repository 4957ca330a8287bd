"""nmpc_gym/VanDerPol-v0."""

from __future__ import annotations

import numpy as np

from nmpc_gym.dynamics import VanDerPolParams
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.rendering import Canvas
from nmpc_gym.references import ReferenceProfile


class VanDerPolEnv(TrackingEnv):
    """Track a reference with the position of a forced Van der Pol oscillator.

    ## Description
    ``x'' - mu (1 - x^2) x' + x = u`` (default mu = 1), integrated with RK4 (2 sub-steps per period).
    The output is x; the unforced system has a stable limit cycle and an unstable origin.

    ## Action Space
    ``Box(-u_limit, u_limit, (1,), float64)``: the forcing u (default limit 10). Finite actions outside
    the limits are saturated.

    ## Observation Space
    ``Box((2 + preview + 1,), float64)``: ``[x, dx, r(t), ..., r(t + preview dt)]`` (see
    ``TrackingTask``); bounds |x| <= 20, |dx| <= 200.

    ## Rewards
    ``-( (x - r)^2 + 1e-3 u^2 )`` per step.

    ## Starting State
    (x, dx) uniform in (0.5, 0) +- 0.1.

    ## Episode End
    Truncation after ``duration`` (6 s); termination when the state leaves its bounds.

    ## Arguments
    As InvertedPendulum-v0, with ``params`` a VanDerPolParams. Named references: step 0.5 -> 1.0 at
    0.2 s; sine sin(2 pi 0.5 t); irregular with A = 1; random levels in [-1, 1].

    ## Version History
    * v0: initial version.
    """

    PARAMS_TYPE = VanDerPolParams
    PROFILE = ReferenceProfile(operating_point=(0.0,), amplitude=(1.0,), start=(0.5,), step_size=(0.5,))
    NOMINAL_STATE = (0.5, 0.0)
    INITIAL_STATE_RANGE = (0.1, 0.1)
    STATE_LIMIT = (20.0, 200.0)
    OUTPUT_WEIGHTS = (1.0,)
    INPUT_WEIGHTS = (1e-3,)

    def _canvas(self) -> Canvas:
        return Canvas(extent=3.0)

    def _draw(self, canvas: Canvas, x: np.ndarray, r: np.ndarray) -> None:
        canvas.line((-2.8, 0), (2.8, 0), 0.03, (120, 120, 120))
        canvas.line((r[0], -0.5), (r[0], 0.5), 0.05, (170, 210, 250))
        canvas.circle((float(np.clip(x[0], -2.9, 2.9)), 0.0), 0.2, (200, 60, 40))
        canvas.line((0, 0), (0, 0.8 * np.tanh(x[1] / 3.0)), 0.06, (40, 60, 90))

"""nmpc_gym/VanDerPol-v0."""

from __future__ import annotations

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.vanderpol import VANDERPOL


class VanDerPolEnv(TrackingEnv):
    """Track a reference with the position of a forced Van der Pol oscillator.

    ## Description
    ``x'' - mu (1 - x^2) x' + k x = u`` (default mu = 1, k = 1: the classic form), integrated with RK4
    (2 sub-steps per period).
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
    As InvertedPendulum-v0, with ``params`` a VanDerPolParams. Fixed references: step 0.5 -> 1.0 at
    0.2 s; sine sin(2 pi 0.5 t); irregular with A = 1; random levels in [-1, 1] (families as for the pendulum).

    ## Version History
    * v0: initial version.
    """

    PLANT = VANDERPOL


class VanDerPolVectorEnv(TrackingVectorEnv):
    """nmpc_gym/VanDerPol-v0 batched: ``gym.make_vec("nmpc_gym/VanDerPol-v0", num_envs=N)`` (see
    ``TrackingVectorEnv``)."""

    SINGLE = VanDerPolEnv

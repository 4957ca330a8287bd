"""nmpc_gym/VanDerPol-v1 (and v0, kept unchanged)."""

from __future__ import annotations

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.docs import document_env
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.vanderpol import VANDERPOL


@document_env
class VanDerPolEnv(TrackingEnv):
    """Track a reference with the position of a forced Van der Pol oscillator.

    ## Description
    ``x'' - mu (1 - x^2) x' + k x = u`` (default mu = 1, k = 1: the classic form), integrated with RK4
    (``substeps`` per period, zero-order hold on the input). The output is x; the unforced system has a
    stable limit cycle and an unstable origin.

    ## Action Space
    ``Box(-u_limit, u_limit, (1,), float64)``: the forcing u (``VanDerPolParams.u_limit``). Finite actions
    outside the limits are saturated (``info["saturated"]``); a wrong shape or a non-finite value raises
    ``ValueError``.

    ## Observation Space
    ``Box((2 + preview + 1,), float64)``: ``[x, dx, r(t), ..., r(t + preview dt)]`` (see ``TrackingTask``).

    ## Rewards
    Minus the stage cost at the new time, ``-(Q (x - r)^2 + R u^2)``.

    ## Starting State
    Uniform around the nominal state (``initial_state_range``), or exactly ``options["initial_state"]``.

    ## Episode End
    Truncation after ``duration`` seconds; termination when the state leaves the observation bounds or
    becomes non-finite (``info["diverged"]``).

    ## Arguments
    ``gym.make("nmpc_gym/VanDerPol-v1", **kwargs)`` takes these keyword arguments (validated as for every
    nmpc_gym env).

    ## Version History
    * v1: the default ``preview`` is 100 samples (1 s at dt 0.01 s) instead of 50: it covers the longest
      recommended prediction horizon on this plant (docs/horizons.md); everything else as v0.
    * v0: initial version (preview 50 samples); registered unchanged for the runs and models that use it.
    """

    PLANT = VANDERPOL


class VanDerPolVectorEnv(TrackingVectorEnv):
    """nmpc_gym/VanDerPol-v1 (and v0) batched: ``gym.make_vec("nmpc_gym/VanDerPol-v1", num_envs=N)`` (see
    ``TrackingVectorEnv``)."""

    SINGLE = VanDerPolEnv

"""nmpc_gym/InvertedPendulum-v0."""

from __future__ import annotations

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.docs import document_env
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.pendulum import PENDULUM


@document_env
class InvertedPendulumEnv(TrackingEnv):
    """Track an angle reference with a torque-driven pendulum held about its unstable upright position.

    ## Description
    A point mass m on a massless rod of length l, driven by a torque u at the pivot, with viscous
    friction b: ``m l^2 theta'' = u + m g l sin(theta) - b theta'``; theta is measured from upright
    (theta = 0 is the unstable equilibrium). The plant is integrated with RK4 (``substeps`` per period,
    zero-order hold on the input). The task is to make theta follow a reference.

    ## Action Space
    ``Box(-u_limit, u_limit, (1,), float64)``: the pivot torque, in physical units. Finite actions outside
    the limits are saturated (``info["saturated"]``); a wrong shape or a non-finite value raises
    ``ValueError``. The limit is the params field named below (``PendulumParams.u_limit``).

    ## Observation Space
    ``Box((2 + preview + 1,), float64)``: the (measured) state followed by the current reference and
    ``preview`` future samples, ``[theta, dtheta, r(t), r(t + dt), ..., r(t + preview dt)]``;
    ``env.unwrapped.task.split(obs)`` returns the two parts (see ``TrackingTask``).

    ## Rewards
    Minus the stage cost at the new time, ``-(Q (theta - r)^2 + R u^2)``; ``info["stage_cost"]`` is the
    cost.

    ## Starting State
    Uniform around the nominal state (``initial_state_range``), drawn from ``env.np_random``; or exactly
    ``options["initial_state"]`` in ``reset``.

    ## Episode End
    Truncation after ``duration`` seconds (the envs are registered without a ``TimeLimit``). Termination
    when the state leaves the observation bounds or becomes non-finite (``info["diverged"]``).

    ## Arguments
    ``gym.make("nmpc_gym/InvertedPendulum-v0", **kwargs)`` takes these keyword arguments (all validated:
    bad values raise ``ValueError`` naming the valid choices; a misspelt keyword raises ``TypeError``).

    ## Version History
    * v0: initial version.
    """

    PLANT = PENDULUM


class InvertedPendulumVectorEnv(TrackingVectorEnv):
    """nmpc_gym/InvertedPendulum-v0 batched: ``gym.make_vec("nmpc_gym/InvertedPendulum-v0", num_envs=N)``
    (see ``TrackingVectorEnv``)."""

    SINGLE = InvertedPendulumEnv

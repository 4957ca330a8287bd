"""nmpc_gym/InvertedPendulum-v0."""

from __future__ import annotations

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.pendulum import PENDULUM


class InvertedPendulumEnv(TrackingEnv):
    """Track an angle reference with a torque-driven pendulum held about its unstable upright position.

    ## Description
    A point mass m on a massless rod of length l, driven by a torque u at the pivot, with viscous
    friction b: ``m l^2 theta'' = u + m g l sin(theta) - b theta'``; theta is measured from upright
    (theta = 0 is the unstable equilibrium). Integrated with RK4 (2 sub-steps per period by default).
    The task is to make theta follow a reference.

    ## Action Space
    ``Box(-u_limit, u_limit, (1,), float64)``: the pivot torque in N m (default limit 20 N m, about
    2 m g l). Finite actions outside the limits are saturated (``info["saturated"]``).

    ## Observation Space
    ``Box((2 + preview + 1,), float64)``: ``[theta, dtheta, r(t), r(t + dt), ..., r(t + preview dt)]``;
    see ``TrackingTask``. Bounds: |theta| <= 8 pi rad, |dtheta| <= 100 rad/s, references within
    |r| <= 8 pi.

    ## Rewards
    ``-( (theta - r)^2 + 1e-4 u^2 )`` per step, at the new time; ``info["stage_cost"]`` is its negative.

    ## Starting State
    theta, dtheta uniform in +-0.05 about 0 (``initial_state_range``), or ``options["initial_state"]``.

    ## Episode End
    Truncation after ``duration`` (default 6 s = 600 steps). Termination when the state leaves its
    bounds or becomes non-finite (``info["diverged"]``).

    ## Arguments
    ``params`` (PendulumParams), ``reference`` (the seeded families "random" (default), "step", "sine",
    "irregular"; the fixed "step_fixed", "sine_fixed", "irregular_fixed"; a mixture; a callable r(t) or an
    array), ``preview`` (50), ``dt`` (0.01 s), ``substeps`` (2), ``duration`` (6 s),
    ``initial_state_range``, ``measurement_noise`` (std per state), ``input_disturbance`` (N m, added
    from ``disturbance_start``), ``latency`` (s), ``randomize``, ``dynamics`` (None: the plant of truth;
    "compiled": the compiled model, what the batched env steps), ``render_mode`` ("rgb_array" or "human").
    Fixed references: step 0 -> 0.5 rad at 0.2 s; sine 0.5 sin(2 pi 0.5 t); irregular with A = 0.5; the
    families draw sizes, times, frequencies and phases around them (``nmpc_gym.references``).

    ## Version History
    * v0: initial version.
    """

    PLANT = PENDULUM


class InvertedPendulumVectorEnv(TrackingVectorEnv):
    """nmpc_gym/InvertedPendulum-v0 batched: ``gym.make_vec("nmpc_gym/InvertedPendulum-v0", num_envs=N)``
    (see ``TrackingVectorEnv``)."""

    SINGLE = InvertedPendulumEnv

"""nmpc_gym/TwoLinkArm-v0."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.docs import document_env
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.arm import ARM, ArmParams, arm_params_from_urdf
from nmpc_gym.plants.arm_pinocchio import PinocchioArm

INERTIAL = ("m1", "m2", "l1", "l2", "lc1", "lc2", "I1", "I2")  # the fields a URDF determines


@document_env(
    arguments={
        "urdf": "a planar 2-DoF URDF file to simulate (two revolute z joints, joint 2 on link 1's x axis, centres "
        "of mass on the link axes); None: the URDF generated from `params`"
    }
)
class TwoLinkArmEnv(TrackingEnv):
    """Track joint references with a planar 2-link arm moving in a vertical plane (Pinocchio model).

    ## Description
    Two revolute joints about z, gravity along -y, q1 from the horizontal and q2 relative to link 1:
    ``(M(q) + diag(J1, J2)) ddq + C(q, dq) dq + g(q) + b dq + fc tanh(dq / eps) = tau`` (J: the reflected rotor
    inertia, ``ArmParams.J1``, ``J2``, 0 by default). The plant of truth is a Pinocchio model (``pin.aba``) built
    from a URDF generated from ``params`` or loaded from ``urdf`` (the armature always from ``params``, as
    ``model.armature``); friction is applied by us. RK4 with ``substeps`` per period, zero-order hold on the input.

    ## Action Space
    ``Box(-u_limit, u_limit, (2,), float64)``: the joint torques (``ArmParams.u_limit1``, ``u_limit2``).
    Finite actions outside the limits are saturated (``info["saturated"]``); a wrong shape or a non-finite
    value raises ``ValueError``.

    ## Observation Space
    ``Box((4 + 2 (preview + 1),), float64)``: ``[q1, q2, dq1, dq2, r1(t), r2(t), r1(t + dt), ...]``
    (time-major; see ``TrackingTask``).

    ## Rewards
    Minus the stage cost at the new time, ``-(sum Q (q - r)^2 + sum R tau^2)``.

    ## Starting State
    Hanging at rest, uniform around the nominal state (``initial_state_range``), or exactly
    ``options["initial_state"]``.

    ## Episode End
    Truncation after ``duration`` seconds; termination when the state leaves the observation bounds or
    becomes non-finite (``info["diverged"]``).

    ## Arguments
    ``gym.make("nmpc_gym/TwoLinkArm-v0", **kwargs)`` takes these keyword arguments (validated as for every
    nmpc_gym env). Without ``params`` and with ``urdf`` the params are read from the file; with both, their
    inertial values must agree. References are about the hanging pose; "circle" and "figure8" are
    end-effector paths turned into joint references by inverse kinematics (elbow q2 > 0; ``ARM.paths``).

    ## Version History
    * v0: initial version.
    """

    PLANT = ARM

    def __init__(self, *, urdf: str | Path | None = None, params: ArmParams | None = None, **kwargs: Any) -> None:
        if urdf is not None and params is None:
            params = arm_params_from_urdf(urdf)
        self.urdf = urdf
        super().__init__(params=params, **kwargs)

    def _make_truth(self, dt: float, substeps: int) -> PinocchioArm:
        # a randomized episode whose inertial values differ from the user's URDF uses the URDF generated from
        # its params (the same planar model: the URDF was checked to follow that convention)
        same = all(getattr(self.params, k) == getattr(self.nominal_params, k) for k in INERTIAL)
        return PinocchioArm(self.params, dt, substeps, urdf=self.urdf if same else None)


class TwoLinkArmVectorEnv(TrackingVectorEnv):
    """nmpc_gym/TwoLinkArm-v0 batched: ``gym.make_vec("nmpc_gym/TwoLinkArm-v0", num_envs=N)``.

    The batch steps the arm's compiled closed-form dynamics M(q) ddq + C dq + g + friction = tau, not Pinocchio:
    the closed form is cross-checked against ``pin.aba`` (tests: <= 1e-9 on the states of a 10 s episode
    under random inputs) and, when the batch is made, against the single env's Pinocchio model over a period
    from random states (a ``urdf`` it does not reproduce is refused). Bit for bit, env i equals the single env
    made with ``dynamics="compiled"`` and reset with seed + i. See ``TrackingVectorEnv``.
    """

    SINGLE = TwoLinkArmEnv

"""nmpc_gym/TwoLinkArm-v0."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.arm import ARM, ArmParams, arm_params_from_urdf
from nmpc_gym.plants.arm_pinocchio import PinocchioArm

INERTIAL = ("m1", "m2", "l1", "l2", "lc1", "lc2", "I1", "I2")  # the fields a URDF determines


class TwoLinkArmEnv(TrackingEnv):
    """Track joint references with a planar 2-link arm moving in a vertical plane (Pinocchio model).

    ## Description
    Two revolute joints about z, gravity along -y, q1 from the horizontal and q2 relative to link 1:
    ``M(q) ddq + C(q, dq) dq + g(q) + b dq + fc tanh(dq / eps) = tau``. The plant of truth is a
    Pinocchio model (``pin.aba``) built from a URDF generated from ``params`` or loaded from ``urdf``;
    friction is applied by us. RK4 with 2 sub-steps per period.

    ## Action Space
    ``Box(-u_limit, u_limit, (2,), float64)``: joint torques in N m (default +-60). Finite actions
    outside the limits are saturated.

    ## Observation Space
    ``Box((4 + 2 (preview + 1),), float64)``: ``[q1, q2, dq1, dq2, r1(t), r2(t), r1(t + dt), ...]``
    (see ``TrackingTask``); bounds |q| <= 50 rad, |dq| <= 200 rad/s.

    ## Rewards
    ``-( |q - r|^2 + 1e-4 |tau|^2 )`` per step.

    ## Starting State
    Hanging at rest, q = (-pi/2, 0), dq = 0, each uniform +- 0.05.

    ## Episode End
    Truncation after ``duration`` (6 s); termination when the state leaves its bounds.

    ## Arguments
    As InvertedPendulum-v0, with ``params`` an ArmParams, plus ``urdf``: a planar 2-DoF URDF (two
    revolute z joints, joint 2 on link 1's x axis, centres of mass on the link axes). Without ``params``
    they are read from the file; with both, their inertial values must agree. References are about
    the hanging pose: step by (0.8, 0.6) rad at 0.2 s, sine/irregular/random with A = (0.8, 0.6) rad,
    and "circle" / "figure8": end-effector paths (radius 0.2 l, period 4 s) turned into joint
    references by inverse kinematics (elbow q2 > 0).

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

"""nmpc_gym/TwoLinkArm-v0."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from nmpc_gym.dynamics import ArmParams, PinocchioArm, arm_params_from_urdf, forward_kinematics, inverse_kinematics
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.rendering import Canvas
from nmpc_gym.references import ReferenceProfile

PATH_PERIOD = 4.0  # period of the Cartesian paths [s]
PATH_SIZE = 0.2  # circle radius / figure-8 half-width [m] for the default 1 m links
PATH_CENTRE_Q = (-np.pi / 2 + 0.3, 1.2)  # joint angles whose end-effector point centres the paths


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

    PARAMS_TYPE = ArmParams
    PROFILE = ReferenceProfile(operating_point=(-np.pi / 2, 0.0), amplitude=(0.8, 0.6), start=(-np.pi / 2, 0.0),
                               step_size=(0.8, 0.6))
    NOMINAL_STATE = (-np.pi / 2, 0.0, 0.0, 0.0)
    INITIAL_STATE_RANGE = (0.05, 0.05, 0.05, 0.05)
    STATE_LIMIT = (50.0, 50.0, 200.0, 200.0)
    OUTPUT_WEIGHTS = (1.0, 1.0)
    INPUT_WEIGHTS = (1e-4, 1e-4)

    def __init__(self, *, urdf: str | Path | None = None, params: ArmParams | None = None, **kwargs) -> None:
        if urdf is not None and params is None:
            params = arm_params_from_urdf(urdf)
        self.urdf = urdf
        super().__init__(params=params, **kwargs)

    def _make_plant(self) -> PinocchioArm:
        return PinocchioArm(self.params, self.dt, self.task.substeps, urdf=self.urdf)

    def path_points(self, name: str, t: np.ndarray) -> np.ndarray:
        """End-effector points (T, 2) of the "circle" or "figure8" path at times t."""
        _, centre = forward_kinematics(np.array(PATH_CENTRE_Q), self.params)
        a = PATH_SIZE * (self.params.l1 + self.params.l2) / 2.0
        w = 2 * np.pi / PATH_PERIOD * np.asarray(t, float)
        if name == "circle":
            d = np.stack([np.cos(w), np.sin(w)], axis=1)
        elif name == "figure8":
            d = np.stack([np.sin(w), np.sin(w) * np.cos(w)], axis=1)
        else:
            raise ValueError(f"unknown path {name!r}; valid: ['circle', 'figure8']")
        return centre + a * d

    def _paths(self) -> Mapping[str, Callable[[np.ndarray], np.ndarray]]:
        return {name: (lambda t, n=name: inverse_kinematics(self.path_points(n, t), self.params))
                for name in ("circle", "figure8")}

    def _canvas(self) -> Canvas:
        return Canvas(extent=1.15 * (self.params.l1 + self.params.l2))

    def _draw(self, canvas: Canvas, x: np.ndarray, r: np.ndarray) -> None:
        w = 0.04 * (self.params.l1 + self.params.l2)
        for q, color, width in ((r, (170, 210, 250), 0.6 * w), (x[:2], (40, 60, 90), w)):
            elbow, ee = forward_kinematics(q, self.params)
            canvas.line((0, 0), elbow, width, color)
            canvas.line(elbow, ee, width, color)
        canvas.circle((0, 0), w, (0, 0, 0))
        _, ee = forward_kinematics(x[:2], self.params)
        canvas.circle(ee, w, (200, 60, 40))

"""The 2-link vertical arm as a Pinocchio model: URDF generation/loading and the arm's plant of truth.

Part of the arm's plant definition (``nmpc_gym.plants.arm`` uses it as ``ARM.true_dynamics``). Pinocchio (its
C++ bindings) is imported when a Pinocchio model is first built, not with this module: importing the plants,
``nmpc_gym.task`` or ``agents`` does not load it.

The arm moves in the x-y plane, joints rotate about z and gravity points along -y, so q1 is measured
from the horizontal. Pinocchio's ``aba`` ignores ``model.damping``/``model.friction``; the viscous
and smooth Coulomb friction of ``ArmParams`` is applied here, as a torque, before calling it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pinocchio as pin


_TOL = 1e-9


def arm_urdf(params: Any) -> str:
    """A URDF (as a string) of the planar 2-link arm described by ``params`` (an ``ArmParams``)."""

    def link(name: str, m: float, lc: float, inertia: float) -> str:
        return (
            f'  <link name="{name}"><inertial><origin xyz="{lc!r} 0 0" rpy="0 0 0"/>'
            f'<mass value="{m!r}"/><inertia ixx="{inertia!r}" iyy="{inertia!r}" izz="{inertia!r}"'
            ' ixy="0" ixz="0" iyz="0"/></inertial></link>\n'
        )

    def joint(name: str, parent: str, child: str, x: float, effort: float) -> str:
        return (
            f'  <joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{x!r} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
            f'<limit lower="-1e6" upper="1e6" effort="{effort!r}" velocity="1e6"/></joint>\n'
        )

    p = params
    return (
        '<?xml version="1.0"?>\n<robot name="two_link_vertical_arm">\n  <link name="base"/>\n'
        + link("link1", p.m1, p.lc1, p.I1)
        + link("link2", p.m2, p.lc2, p.I2)
        + '  <link name="ee"/>\n'
        + joint("joint1", "base", "link1", 0.0, p.u_limit1)
        + joint("joint2", "link1", "link2", p.l1, p.u_limit2)
        + f'  <joint name="ee_fixed" type="fixed"><parent link="link2"/><child link="ee"/>'
        f'<origin xyz="{p.l2!r} 0 0" rpy="0 0 0"/></joint>\n</robot>\n'
    )


_PINOCCHIO: Any = None  # the pinocchio module once imported


def _pin() -> Any:
    """The ``pinocchio`` module (PyPI ``pin``), imported on first use (then a global read: ``step`` calls it)."""
    global _PINOCCHIO
    if _PINOCCHIO is None:
        import pinocchio

        _PINOCCHIO = pinocchio
    return _PINOCCHIO


def _build(urdf: str | Path | None, params: Any) -> pin.Model:
    pin = _pin()
    if urdf is None:
        return pin.buildModelFromXML(arm_urdf(params))
    path = Path(urdf)
    if not path.is_file():
        raise ValueError(f"urdf must be the path of an existing URDF file, got {str(urdf)!r}")
    return pin.buildModelFromUrdf(str(path))


def _planar_2dof(model: pin.Model, source: str) -> None:
    ok = model.nq == 2 and model.nv == 2 and all(model.joints[i].shortname() == "JointModelRZ" for i in (1, 2))
    if not ok:
        kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
        raise ValueError(f"{source}: expected two revolute joints about z (JointModelRZ, nq = 2), got {kinds}")
    M2 = model.jointPlacements[2]
    for i in (1, 2):
        c = model.inertias[i].lever
        if abs(c[1]) > _TOL or abs(c[2]) > _TOL:
            raise ValueError(f"{source}: the centre of mass of link {i} must lie on its x axis, got {c}")
    if (
        not np.allclose(M2.rotation, np.eye(3), atol=_TOL)
        or abs(M2.translation[1]) > _TOL
        or abs(M2.translation[2]) > _TOL
        or not np.allclose(model.jointPlacements[1].rotation, np.eye(3))
    ):
        raise ValueError(f"{source}: joint 2 must sit on link 1's x axis with no rotation")


def inertial_from_urdf(urdf: str | Path) -> dict[str, float]:
    """The inertial values (m1, m2, l1, l2, lc1, lc2, I1, I2) of a planar 2-DoF URDF.

    The URDF must have two revolute joints about z, joint 2 placed on link 1's x axis and each link's
    centre of mass on its x axis (the convention of ``arm_urdf``). l2 is read from a frame fixed to
    link 2 (the end effector) when there is one, else taken as 2 * lc2.
    """
    pin = _pin()
    model = _build(urdf, None)
    _planar_2dof(model, str(urdf))
    l2 = None
    for fr in model.frames:
        if fr.parentJoint == 2 and fr.type == pin.FrameType.FIXED_JOINT and abs(fr.placement.translation[0]) > _TOL:
            l2 = float(fr.placement.translation[0])
    I = model.inertias
    values = dict(
        m1=float(I[1].mass),
        m2=float(I[2].mass),
        l1=float(model.jointPlacements[2].translation[0]),
        lc1=float(I[1].lever[0]),
        lc2=float(I[2].lever[0]),
        I1=float(I[1].inertia[2, 2]),
        I2=float(I[2].inertia[2, 2]),
    )
    values["l2"] = l2 if l2 is not None else 2.0 * values["lc2"]
    return values


class PinocchioArm:
    """Plant of truth of the arm: Pinocchio forward dynamics (``pin.aba``) plus our joint friction.

    The armature (``params.J1``, ``params.J2``, the reflected rotor inertias) is set as ``model.armature``, which
    ``aba`` and ``crba`` add to the diagonal of the mass matrix; it always comes from ``params``, also with a
    ``urdf`` (a URDF carries no armature).

    Args:
        params: the arm's parameters. With ``urdf=None`` the model is generated from them.
        dt: control period [s].
        substeps: RK4 steps per period.
        urdf: optional path of a planar 2-DoF URDF; its inertial values must agree with ``params``
            (build ``params`` with ``arm_params_from_urdf``); friction, armature and limits come from ``params``.
    """

    def __init__(self, params: Any, dt: float, substeps: int, urdf: str | Path | None = None) -> None:
        self.params = params
        self.model = _build(urdf, params)
        _planar_2dof(self.model, str(urdf) if urdf is not None else "generated URDF")
        if urdf is not None:
            from_file = inertial_from_urdf(urdf)
            bad = {
                k: (v, getattr(params, k))
                for k, v in from_file.items()
                if k != "l2" and not math.isclose(v, getattr(params, k), rel_tol=1e-9, abs_tol=1e-12)
            }
            if bad:
                raise ValueError(
                    f"params disagree with the URDF {str(urdf)!r} on {bad} (file, params); "
                    "build params with nmpc_gym.plants.arm_params_from_urdf(urdf, ...)"
                )
        self.model.gravity.linear = np.array([0.0, -params.g, 0.0])
        # The reflected rotor inertia (ArmParams.J1, J2), added to the diagonal of M by aba and crba. Always from
        # params, also with a user's URDF (URDF has no armature element; any value the parser set is overwritten).
        self.model.armature = np.array([float(params.J1), float(params.J2)])
        self.data = self.model.createData()
        self.dt, self.substeps = float(dt), int(substeps)
        self._q = np.zeros(2)
        self._v = np.zeros(2)
        self._tau = np.zeros(2)

    def acceleration(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """ddq from Pinocchio's ABA with our friction torque subtracted from ``tau``."""
        p = self.params
        fr = np.array(
            [
                p.b1 * dq[0] + p.fc1 * math.tanh(dq[0] / p.coulomb_eps),
                p.b2 * dq[1] + p.fc2 * math.tanh(dq[1] / p.coulomb_eps),
            ]
        )
        return _pin().aba(self.model, self.data, np.asarray(q, float), np.asarray(dq, float), tau - fr).copy()

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """RK4 over one control period with ``u`` held (a new array): ``substeps`` steps of dt / substeps."""
        return self.advance(x, u, self.dt / self.substeps, self.substeps)

    def advance(self, x: np.ndarray, u: np.ndarray, h: float, n: int = 1) -> np.ndarray:
        """``n`` RK4 steps of any size ``h`` [s] with ``u`` held (a new array); ``step`` is its h = dt / substeps,
        n = substeps (an env's latency splits a sub-step with n = 1 and a fraction of h).

        The hot path of the env: Python floats around ``pin.aba`` (a 2-DoF state makes numpy
        temporaries the dominant cost), friction applied to the torque before each call.
        """
        p = self.params
        b1, b2, f1, f2, ieps = p.b1, p.b2, p.fc1, p.fc2, 1.0 / p.coulomb_eps
        aba, model, data, qa, va, ta = _pin().aba, self.model, self.data, self._q, self._v, self._tau
        u1, u2 = float(u[0]), float(u[1])
        tanh = math.tanh
        q1, q2, v1, v2 = x.tolist()
        hh, h6 = 0.5 * h, h / 6.0
        for _ in range(n):
            # stage 1 at (q, v)
            qa[0], qa[1], va[0], va[1] = q1, q2, v1, v2
            ta[0], ta[1] = u1 - b1 * v1 - f1 * tanh(v1 * ieps), u2 - b2 * v2 - f2 * tanh(v2 * ieps)
            a1, c1 = aba(model, data, qa, va, ta).tolist()
            # stage 2 at (q + h/2 v, v + h/2 a1)
            w1, w2 = v1 + hh * a1, v2 + hh * c1
            qa[0], qa[1], va[0], va[1] = q1 + hh * v1, q2 + hh * v2, w1, w2
            ta[0], ta[1] = u1 - b1 * w1 - f1 * tanh(w1 * ieps), u2 - b2 * w2 - f2 * tanh(w2 * ieps)
            a2, c2 = aba(model, data, qa, va, ta).tolist()
            # stage 3 at (q + h/2 w, v + h/2 a2)
            z1, z2 = v1 + hh * a2, v2 + hh * c2
            qa[0], qa[1], va[0], va[1] = q1 + hh * w1, q2 + hh * w2, z1, z2
            ta[0], ta[1] = u1 - b1 * z1 - f1 * tanh(z1 * ieps), u2 - b2 * z2 - f2 * tanh(z2 * ieps)
            a3, c3 = aba(model, data, qa, va, ta).tolist()
            # stage 4 at (q + h z, v + h a3)
            s1, s2 = v1 + h * a3, v2 + h * c3
            qa[0], qa[1], va[0], va[1] = q1 + h * z1, q2 + h * z2, s1, s2
            ta[0], ta[1] = u1 - b1 * s1 - f1 * tanh(s1 * ieps), u2 - b2 * s2 - f2 * tanh(s2 * ieps)
            a4, c4 = aba(model, data, qa, va, ta).tolist()
            q1 += h6 * (v1 + 2.0 * (w1 + z1) + s1)
            q2 += h6 * (v2 + 2.0 * (w2 + z2) + s2)
            v1 += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            v2 += h6 * (c1 + 2.0 * (c2 + c3) + c4)
        return np.array((q1, q2, v1, v2))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) + diag(J1, J2) from Pinocchio's CRBA (the armature included)."""
        return _pin().crba(self.model, self.data, np.asarray(q, float)).copy()

    def bias_torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, dq) dq + g(q) from Pinocchio's RNEA with zero acceleration (no friction)."""
        return _pin().rnea(self.model, self.data, np.asarray(q, float), np.asarray(dq, float), np.zeros(2)).copy()

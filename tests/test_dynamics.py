import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nmpc_gym.dynamics import Model, integrators
from nmpc_gym.dynamics.integrators import rk4_advance, rk4_inplace, specialise
from nmpc_gym.plants import (
    ARM,
    PENDULUM,
    VANDERPOL,
    ArmParams,
    PendulumParams,
    VanDerPolParams,
    arm_params_from_urdf,
    forward_kinematics,
    inverse_kinematics,
)
from nmpc_gym.plants.arm import arm_mcg
from nmpc_gym.plants.arm_pinocchio import PinocchioArm, arm_urdf

NOMINAL_ARM = ArmParams()


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-5, 5, (n, 2)), rng.uniform(-60, 60, (n, 2))


SMALL_ARM = dataclasses.replace(NOMINAL_ARM, m2=0.3, l1=0.4, lc1=0.15, lc2=0.1, I2=0.004)
ARMATURE_ARM = dataclasses.replace(NOMINAL_ARM, J1=0.3, J2=0.15)  # the rig's lab armature (ARM_LAB.armature)
SMALL_ARMATURE_ARM = dataclasses.replace(SMALL_ARM, J1=0.3, J2=0.15)


@pytest.mark.parametrize(
    "params", [NOMINAL_ARM, SMALL_ARM, ARMATURE_ARM, SMALL_ARMATURE_ARM], ids=["nominal", "small", "J", "small-J"]
)
def test_closed_form_matches_pinocchio(params):
    arm = PinocchioArm(params, 0.01, 2)
    p = params.to_array()
    for q, dq, tau in zip(*random_states(250), strict=True):
        M, C, G = arm_mcg(q, dq, p)
        assert np.abs(M - arm.mass_matrix(q)).max() <= 1e-9
        assert np.abs(C @ dq + G - arm.bias_torque(q, dq)).max() <= 1e-9
        x = np.concatenate([q, dq])
        ddq = Model(ARM, params, 0.01).f(x, tau)[2:]
        assert np.abs(ddq - arm.acceleration(q, dq, tau)).max() <= 1e-9


@pytest.mark.parametrize("params", [NOMINAL_ARM, ARMATURE_ARM], ids=["nominal", "J"])
def test_closed_form_step_matches_pinocchio_plant(params):
    arm, model = PinocchioArm(params, 0.01, 2), Model(ARM, params, 0.01, 2)
    for q, dq, tau in zip(*random_states(200, seed=1), strict=True):
        x = np.concatenate([q, dq])
        assert np.abs(model.step(x, tau) - arm.step(x, tau)).max() <= 1e-10


def test_armature_adds_to_the_diagonal_of_the_mass_matrix_only():
    """J1 enters M11 only, J2 M22 only (M12 is unchanged: no ArmParams inertia can express that), in the closed
    form and in Pinocchio (model.armature); J = 0 is the ideal arm exactly."""
    q = np.array([0.4, -1.1])
    M0, _, _ = arm_mcg(q, np.zeros(2), NOMINAL_ARM.to_array())
    M, _, _ = arm_mcg(q, np.zeros(2), ARMATURE_ARM.to_array())
    np.testing.assert_allclose(M - M0, np.diag([0.3, 0.15]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(
        PinocchioArm(ARMATURE_ARM, 0.01, 2).mass_matrix(q) - M0, np.diag([0.3, 0.15]), atol=1e-12
    )
    np.testing.assert_array_equal(PinocchioArm(NOMINAL_ARM, 0.01, 2).model.armature, [0.0, 0.0])
    assert ArmParams.field_names()[-2:] == ("J1", "J2")  # appended: the earlier to_array() indices are unchanged
    for bad in ({"J1": -0.1}, {"J2": -1e-3}):
        with pytest.raises(ValueError):
            ArmParams(**bad)


def test_batched_rollouts_agree_with_the_pinocchio_plant():
    arm, model = PinocchioArm(NOMINAL_ARM, 0.01, 2), Model(ARM, NOMINAL_ARM, 0.01, 2)
    x0 = np.array([-1.2, 0.7, 1.0, -2.0])
    U = np.array([[3.0, -1.0], [3.001, -1.0], [3.0, -0.999]])  # an nMPC batch: free + finite-difference steps
    Y = model.rollout_outputs(x0, U, 20)
    for b, u in enumerate(U):
        x = x0.copy()
        for k in range(20):
            x = arm.step(x, u)
            assert np.abs(Y[b, k] - x[:2]).max() <= 1e-10


def test_rollout_outputs_match_repeated_steps():
    model = Model(ARM, NOMINAL_ARM, 0.01, 2)
    x0 = np.array([-1.4, 0.3, 0.5, -0.2])
    U = np.array([[0.0, 0.0], [5.0, -3.0], [20.0, 1.0]])
    Y = model.rollout_outputs(x0, U, 15)
    for b, u in enumerate(U):
        x = x0.copy()
        for k in range(15):
            x = model.step(x, u)
            np.testing.assert_array_equal(Y[b, k], x[:2])


def pendulum_energy(x, p):
    return 0.5 * p.m * p.l**2 * x[1] ** 2 + p.m * p.g * p.l * np.cos(x[0])


def test_undamped_pendulum_energy_drift_default_accuracy():
    p = PendulumParams(b=0.0)
    model = Model(PENDULUM, p, 0.01, 2)  # the env's default integration settings
    x = np.array([0.3, 0.0])  # from upright it swings all the way round: a demanding orbit
    e0 = pendulum_energy(x, p)
    for _ in range(1000):  # 10 s
        x = model.step(x, np.zeros(1))
    assert abs(pendulum_energy(x, p) - e0) / abs(e0) < 1e-6


def test_linear_van_der_pol_matches_analytic_solution():
    model = Model(VANDERPOL, VanDerPolParams(mu=0.0), 0.01, 2)
    x = np.array([1.0, 0.0])
    for _ in range(1000):
        x = model.step(x, np.array([0.5]))
    t = 10.0  # x'' + x = 0.5 from (1, 0): x = 0.5 + 0.5 cos t
    np.testing.assert_allclose(x, [0.5 + 0.5 * np.cos(t), -0.5 * np.sin(t)], atol=1e-8)


def test_arm_default_accuracy_against_tight_ode_solution():
    arm = PinocchioArm(NOMINAL_ARM, 0.01, 2)
    model = Model(ARM, NOMINAL_ARM, 0.01, 2)
    x0, u = np.array([-1.0, 0.5, 0.0, 0.0]), np.array([5.0, -2.0])
    sol = solve_ivp(lambda t, x: model.f(x, u), (0, 2.0), x0, rtol=1e-12, atol=1e-12, t_eval=[2.0])
    x = x0
    for _ in range(200):
        x = arm.step(x, u)
    err = np.abs(x - sol.y[:, -1])
    assert err[:2].max() < 1e-6 and err[2:].max() < 1e-5  # rad, rad/s after 2 s of a constant input from rest


@pytest.mark.parametrize("substeps,q_tol,dq_tol", [(2, 5e-5, 9e-3), (8, 5e-6, 1.1e-3)])
def test_arm_one_period_accuracy_under_random_inputs(substeps, q_tol, dq_tol):
    """Worst one-period error over a trajectory of random torques within the limits (the README's claim).

    Measured at 2 sub-steps: 2.6e-5 rad and 4.5e-3 rad/s (the stiff tanh Coulomb term as velocities cross
    zero); at 8: 2.3e-6 and 5.5e-4 (the error shrinks with the step: the control case). Over seconds the
    random-torque arm is chaotic and such errors grow (about 1e-2 rad after 2 s), as for any fixed step.
    """
    arm, model = PinocchioArm(NOMINAL_ARM, 0.01, substeps), Model(ARM, NOMINAL_ARM, 0.01, 2)
    rng = np.random.default_rng(0)
    x, worst = np.array([-np.pi / 2, 0.0, 0.0, 0.0]), np.zeros(4)
    for _ in range(200):
        u = rng.uniform(-60.0, 60.0, 2)
        sol = solve_ivp(lambda t, z, u=u: model.f(z, u), (0, 0.01), x, rtol=1e-12, atol=1e-12, method="DOP853")
        exact = sol.y[:, -1]
        worst = np.maximum(worst, np.abs(arm.step(x, u) - exact))
        x = exact
    assert worst[:2].max() < q_tol and worst[2:].max() < dq_tol, worst


@pytest.mark.parametrize("seed", range(3))
def test_kernels_read_every_parameter_by_name(seed):
    """The compiled dynamics against by-name references for random params: the pendulum and Van der Pol
    equations written here, Pinocchio (reading ArmParams by attribute) for the arm; every field is drawn."""
    rng = np.random.default_rng(seed)
    pend = PendulumParams(
        m=rng.uniform(0.5, 2),
        l=rng.uniform(0.5, 2),
        b=rng.uniform(0, 1),
        g=rng.uniform(5, 15),
        u_limit=rng.uniform(5, 30),
    )
    vdp = VanDerPolParams(mu=rng.uniform(0, 3), u_limit=rng.uniform(1, 20), k=rng.uniform(0.5, 3))
    arm = ArmParams(**{f: rng.uniform(0.05, 1.0) for f in ArmParams.field_names()})
    for _ in range(20):
        x, u = rng.uniform(-2, 2, 2), rng.uniform(-5, 5, 1)
        th, w = x
        np.testing.assert_allclose(
            Model(PENDULUM, pend, 0.01).f(x, u)[1],
            (u[0] + pend.m * pend.g * pend.l * np.sin(th) - pend.b * w) / (pend.m * pend.l**2),
            rtol=1e-12,
        )
        np.testing.assert_allclose(
            Model(VANDERPOL, vdp, 0.01).f(x, u)[1], vdp.mu * (1 - th**2) * w - vdp.k * th + u[0], rtol=1e-12, atol=1e-12
        )
        q, dq, tau = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2), rng.uniform(-5, 5, 2)
        np.testing.assert_allclose(
            Model(ARM, arm, 0.01).f(np.concatenate([q, dq]), tau)[2:],
            PinocchioArm(arm, 0.01, 2).acceleration(q, dq, tau),
            rtol=1e-9,
            atol=1e-9,
        )
    assert PendulumParams.index().g == PendulumParams.field_names().index("g")  # generated from the fields
    np.testing.assert_array_equal(
        pend.to_array()[list(PendulumParams.index())], [getattr(pend, f) for f in PendulumParams.index()._fields]
    )


def test_input_gain_and_static_input():
    x = np.array([-1.2, 0.4, 0.0, 0.0])
    model = Model(ARM, NOMINAL_ARM, 0.01)
    M, _, G = arm_mcg(x[:2], x[2:], NOMINAL_ARM.to_array())
    np.testing.assert_allclose(model.input_gain(x) @ M, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(model.static_input(x[:2]), G)
    # holding the static input keeps the (frictionless at rest) arm still
    np.testing.assert_allclose(model.step(x, G), x, atol=1e-12)
    pend = Model(PENDULUM, PendulumParams(), 0.01)
    np.testing.assert_allclose(pend.input_gain(np.zeros(2)), [[1.0]])
    x = np.array([0.3, 0.0])
    np.testing.assert_allclose(pend.step(x, pend.static_input(x[:1])), x, atol=1e-12)


@pytest.mark.parametrize(
    "cls,field,value",
    [
        (PendulumParams, "m", -1.0),
        (PendulumParams, "l", 0.0),
        (PendulumParams, "b", -0.1),
        (VanDerPolParams, "u_limit", 0.0),
        (VanDerPolParams, "mu", float("nan")),
        (ArmParams, "m2", -1.0),
        (ArmParams, "I1", 0.0),
        (ArmParams, "fc1", -1.0),
        (ArmParams, "l1", "1"),
    ],
)
def test_bad_params_raise_naming_the_field(cls, field, value):
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_params_are_frozen_and_replace_makes_a_mismatched_copy():
    p = PendulumParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m = 2.0  # type: ignore[misc]
    q = dataclasses.replace(p, m=1.2)
    assert q.m == 1.2 and p.m == 1.0


def test_model_rejects_bad_integration_settings():
    with pytest.raises(ValueError, match="dt"):
        Model(PENDULUM, PendulumParams(), 0.0)
    with pytest.raises(ValueError, match="substeps"):
        Model(PENDULUM, PendulumParams(), 0.01, 0)


def test_urdf_round_trip_and_user_urdf(tmp_path):
    p = dataclasses.replace(NOMINAL_ARM, m1=2.0, lc2=0.3, I2=0.05, l2=0.8)
    path = tmp_path / "arm.urdf"
    path.write_text(arm_urdf(p))
    assert arm_params_from_urdf(path, b1=p.b1) == p
    arm = PinocchioArm(p, 0.01, 2, urdf=path)
    x, u = np.array([-1.0, 0.2, 0.1, 0.0]), np.array([3.0, 1.0])
    np.testing.assert_allclose(arm.step(x, u), Model(ARM, p, 0.01).step(x, u), atol=1e-10)
    with pytest.raises(ValueError, match="disagree"):
        PinocchioArm(NOMINAL_ARM, 0.01, 2, urdf=path)
    # a URDF has no armature: it comes from params (with the URDF's inertials, from arm_params_from_urdf)
    pj = arm_params_from_urdf(path, b1=p.b1, J1=0.3, J2=0.15)
    arm = PinocchioArm(pj, 0.01, 2, urdf=path)
    np.testing.assert_array_equal(arm.model.armature, [0.3, 0.15])
    np.testing.assert_allclose(arm.step(x, u), Model(ARM, pj, 0.01).step(x, u), atol=1e-10)


def test_bad_urdfs_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="existing URDF"):
        arm_params_from_urdf(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text(arm_urdf(NOMINAL_ARM).replace('<axis xyz="0 0 1"/>', '<axis xyz="1 0 0"/>', 1))
    with pytest.raises(ValueError, match="revolute joints about z"):
        arm_params_from_urdf(bad)
    with pytest.raises(ValueError, match="unknown ArmParams fields"):
        ok = tmp_path / "ok.urdf"
        ok.write_text(arm_urdf(NOMINAL_ARM))
        arm_params_from_urdf(ok, mass=1.0)


def test_inverse_kinematics_round_trip():
    q = np.array([[-1.2, 0.8], [-0.3, 1.5], [0.4, 0.2]])
    _, ee = forward_kinematics(q, NOMINAL_ARM)
    np.testing.assert_allclose(inverse_kinematics(ee, NOMINAL_ARM), q, atol=1e-12)
    with pytest.raises(ValueError, match="out of reach"):
        inverse_kinematics(np.array([[3.0, 0.0]]), NOMINAL_ARM)


# -- the specialisation compiles templates from the module that owns them ----------------------------------------
KERNELS = ("two_periods", "first_stage_given")  # this test module owns two templates on the dynamics' RK4


def two_periods(x, u, p, h, nsub):
    n = x.shape[0]
    y = x.copy()
    k1, k2, k3, k4, tmp = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    rk4_inplace(y, u, p, h, nsub, k1, k2, k3, k4, tmp)
    rk4_inplace(y, u, p, h, nsub, k1, k2, k3, k4, tmp)
    return y


def first_stage_given(x, u, p, h, f0):
    n = x.shape[0]
    y = x.copy()
    rk4_advance(y, u, p, h, f0, np.empty(n), np.empty(n), np.empty(n), np.empty(n))
    return y


@pytest.mark.parametrize("plant", [PENDULUM, VANDERPOL, ARM], ids=lambda p: p.name)
def test_an_owner_modules_templates_compile_for_each_plant(plant):
    """A template of another module (here this one) on the dynamics' RK4 is that RK4, bit for bit: two periods are
    two ``Model.step``; a step from a given first stage f(x, u) is one RK4 sub-step (``rk4_advance``)."""
    model = plant.make_model(dt=0.02, substeps=3)
    rng = np.random.default_rng(1)
    x, u = plant.rest_state(np.zeros(plant.ny)) + 0.1 * rng.normal(size=plant.nx), rng.normal(size=plant.nu)
    own = specialise(plant.deriv, __name__)
    assert own is specialise(plant.deriv, __name__) and not hasattr(plant.kernels, "two_periods")
    got = own.two_periods(x, u, model.p_array, model.rk4_step, model.substeps)
    assert got.tobytes() == model.step(model.step(x, u), u).tobytes()
    one = plant.make_model(dt=model.rk4_step, substeps=1)
    assert (
        own.first_stage_given(x, u, model.p_array, model.rk4_step, model.f(x, u)).tobytes() == one.step(x, u).tobytes()
    )
    assert own.tag != plant.kernels.tag  # the cache name also covers the dynamics' source, which the owner inlines


def test_specialise_refuses_what_is_not_an_owner_of_templates():
    with pytest.raises(ValueError, match=r"'nmpc_gym.references' has no kernel templates.*KERNELS"):
        specialise(PENDULUM.deriv, "nmpc_gym.references")
    with pytest.raises(ValueError, match=r"importable module.*'no_such_module'"):
        specialise(PENDULUM.deriv, "no_such_module")
    with pytest.raises(ValueError, match="must be a numba.njit function"):
        specialise(PENDULUM.deriv.py_func, __name__)
    assert set(integrators.KERNELS) == {"rk4_advance", "rk4_inplace", "rk4", "rollout_outputs", "input_gain"}

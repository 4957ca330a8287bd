"""Identification of a rig from data (nmpc_gym.identification): the fit recovers a simulated rig's equivalent model
(against ``oracle``), Pinocchio's regressor agrees with the least squares, the fit without the actuator model is
measurably wrong, bad inputs raise with the value, and the result is deterministic and round-trips through JSON.

The tolerances are set near what was measured (10 s experiments on the rig below, seed 0) with the slack stated."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from experiments import identify as cli
from nmpc_gym import identification as ident
from nmpc_gym.plants.arm import ArmParams
from nmpc_gym.plants.pendulum import PendulumParams
from nmpc_gym.realism import Realism

ARM_RIG = Realism(
    armature=(0.3, 0.15), dead_zone=0.03, torque_gain=0.9, viscous=(1.0, 0.3), coulomb=(1.0, 0.5),
    encoder_counts=4096, velocity="difference", velocity_cutoff=10.0, latency=3e-3,
)  # fmt: skip
PENDULUM_RIG = Realism(
    dead_zone=0.03, torque_gain=0.9, viscous=0.1, encoder_counts=4096, velocity="difference", velocity_cutoff=10.0,
    latency=5e-3,
)  # fmt: skip
DURATION = 10.0


@pytest.fixture(scope="module")
def arm_env():
    return gym.make("nmpc_gym/TwoLinkArm-v0", realism=ARM_RIG)


@pytest.fixture(scope="module")
def arm_truth(arm_env):
    return ident.oracle(arm_env, 0)


@pytest.fixture(scope="module")
def arm_lsq(arm_env):
    return ident.identify(arm_env, seed=0, duration=DURATION)


def test_oracle_is_the_rigs_equivalent_model(arm_env, arm_truth):
    k = 0.9
    p = arm_truth.params
    assert math.isclose(p.J1, 0.3 / k) and math.isclose(p.J2, 0.15 / k)
    assert math.isclose(p.b1, (0.1 + 1.0) / k) and math.isclose(p.fc2, (0.1 + 0.5) / k)
    assert math.isclose(p.m1, 1.0 / k) and math.isclose(p.I2, 0.1 / k)  # the link inertials scale too
    assert p.l1 == 1.0 and p.lc2 == 0.5 and p.g == 9.81  # geometry does not
    assert arm_truth.torque_gain == k and arm_truth.dead_zone == (0.03 * 60.0, 0.03 * 60.0)
    assert math.isclose(arm_truth.delay, 3e-3)
    # a rig id draws the same rig for the same seed
    rig = gym.make("nmpc_gym/TwoLinkArmRig-v0")
    a, b = ident.oracle(rig, 4), ident.oracle(rig, 4)
    assert a.params == b.params and a.realism == b.realism and ident.oracle(rig, 5).params != a.params


def test_lsq_recovers_the_simulated_rig(arm_lsq, arm_truth):
    r, truth = arm_lsq, arm_truth
    err = ident.errors(r, truth)
    # measured (seed 0, 10 s): J1 +4.9 %, J2 +1.4 %, gain -0.65 %, dead zone -0.04 / -0.03 % u_max, delay -1.0 ms;
    # tolerances 2x (J1) to 3x (the others) the measured error
    assert abs(err["J1"]) < 0.10 and abs(err["J2"]) < 0.04, err
    assert abs(err["torque_gain"]) < 0.02, err
    assert abs(err["dead_zone1"]) < 0.003 and abs(err["dead_zone2"]) < 0.003, err  # of u_max
    assert abs(r.delay - truth.delay) < 1.5e-3, (r.delay, truth.delay)  # the grid's 1 ms step, half a step of slack
    # friction is identified worse (measured b1 -18 %, b2 -8 %, fc1 +10 %, fc2 +9 %): a loose bound
    for f in ("b1", "b2", "fc1", "fc2"):
        assert abs(err[f]) < 0.5, (f, err)
    # the held-out simulations: the identified model is far closer to the rig than the nominal one (0.040 vs 3.06)
    assert r.fit < 0.1 and r.fit_nominal > 10 * r.fit, (r.fit, r.fit_nominal)
    # the standard errors are finite, positive and cover the inertias' error within 4 sigma
    for f in r.fields:
        assert math.isfinite(r.std[f]) and r.std[f] > 0
    for f in ("J1", "J2"):
        assert abs(getattr(r.params, f) - getattr(truth.params, f)) < 4 * r.std[f] + 0.01, (f, r.std)
    # the params are the unit-gain equivalent: the held link inertials are the nominal ones over the fitted gain
    assert math.isclose(r.params.m1, 1.0 / r.torque_gain) and math.isclose(r.params.I1, 0.1 / r.torque_gain)
    assert isinstance(r.params, ArmParams) and r.fields == ("J1", "J2", "b1", "b2", "fc1", "fc2")


def test_regressor_agrees_with_the_least_squares(arm_env, arm_lsq, arm_truth):
    reg = ident.identify(arm_env, seed=0, duration=DURATION, method="regressor")
    assert reg.method == "regressor" and reg.delay == arm_lsq.delay
    # measured: the inertias 1.8 % / 0.4 % apart, the gain 0.7 %, b and fc 1-2 %; tolerances about 3x or more
    for f in ("J1", "J2"):
        assert abs(getattr(reg.params, f) / getattr(arm_lsq.params, f) - 1) < 0.05, f
    assert abs(reg.torque_gain / arm_lsq.torque_gain - 1) < 0.03
    for f in ("b1", "b2", "fc1", "fc2"):
        assert abs(getattr(reg.params, f) / getattr(arm_lsq.params, f) - 1) < 0.3, f
    for j in range(2):
        assert abs(reg.dead_zone_fraction[j] - arm_lsq.dead_zone_fraction[j]) < 0.005
    err = ident.errors(reg, arm_truth)
    assert abs(err["J1"]) < 0.08 and abs(err["J2"]) < 0.08, err


def test_without_the_actuator_model_the_fit_is_wrong(arm_env, arm_lsq, arm_truth):
    bare = ident.identify(arm_env, seed=0, duration=DURATION, actuator=False)
    assert bare.torque_gain == 1.0 and bare.dead_zone == (0.0, 0.0)
    err, good = ident.errors(bare, arm_truth), ident.errors(arm_lsq, arm_truth)
    # measured: J1 +58 %, J2 +54 % (the dead zone and the 10 % gain error land in the inertias); the full fit's 5 / 1 %;
    # the bounds at half the measured errors
    assert err["J1"] > 0.29 and err["J2"] > 0.27, err
    assert abs(err["J1"]) > 5 * abs(good["J1"]) and abs(err["J2"]) > 5 * abs(good["J2"])
    assert bare.fit > 3 * arm_lsq.fit  # and it predicts the held-out data worse (measured 0.32 vs 0.040)


def test_pendulum_identifies_its_mass_gain_and_dead_zone():
    env = gym.make("nmpc_gym/InvertedPendulum-v0", realism=PENDULUM_RIG)
    r, truth = ident.identify(env, seed=0, duration=DURATION), ident.oracle(env, 0)
    err = ident.errors(r, truth)
    assert isinstance(r.params, PendulumParams) and r.fields == ("m", "b")
    # measured: m +1.4 %, gain -1.4 %, dead zone -0.20 % u_max, b +24 %, delay +1 ms; tolerances 2-3x
    assert abs(err["m"]) < 0.03 and abs(err["torque_gain"]) < 0.03, err
    assert abs(err["dead_zone1"]) < 0.006 and abs(err["b"]) < 0.5, err
    assert abs(r.delay - truth.delay) < 2.5e-3
    # the gain comes from the nominal mass (held): m / k is the fitted mass
    assert math.isclose(r.params.m, 1.0 / r.torque_gain)


def test_deterministic_and_json_round_trip(arm_env, arm_lsq, tmp_path):
    again = ident.identify(arm_env, seed=0, duration=DURATION)
    assert again.to_json() == arm_lsq.to_json()  # bit-identical (floats written with repr)
    assert again == arm_lsq
    d = json.loads(arm_lsq.to_json())
    for key in ("params", "std", "torque_gain", "dead_zone", "delay", "fit", "seed", "env_id", "duration"):
        assert key in d
    assert d["env_id"] == "nmpc_gym/TwoLinkArm-v0" and d["nmpc_gym_version"] == nmpc_gym.__version__
    path = tmp_path / "model.json"
    path.write_text(arm_lsq.to_json())
    back = ident.load(path)
    assert back.params == arm_lsq.params and back.std == arm_lsq.std and back.delay == arm_lsq.delay
    with pytest.raises(ValueError, match="'arm' plant, not 'pendulum'"):
        ident.IdentificationResult.from_json(arm_lsq.to_json(), nmpc_gym.plants.pendulum.PENDULUM)


def test_other_fields_fit_or_raise_when_not_identifiable(arm_env, arm_truth):
    r = ident.identify(arm_env, seed=0, duration=DURATION, fields=("J1", "J2", "b1", "b2", "fc1", "fc2", "lc2"))
    err = ident.errors(r, arm_truth)
    # measured: lc2 -1.9 %, J1 -2.0 %, J2 +2.5 %, gain -2.3 %; tolerances about 3x
    assert abs(err["lc2"]) < 0.06 and abs(err["J1"]) < 0.06 and abs(err["J2"]) < 0.08, err
    assert abs(err["torque_gain"]) < 0.07, err
    # a link mass with both armatures free: the gain runs to its bound (the scale is barely anchored): a clear error
    with pytest.raises(ValueError, match=r"\['J1', 'J2', 'm2'\] is not identifiable.*torque_gain = 0.5"):
        ident.identify(arm_env, seed=0, duration=DURATION, fields=("J1", "J2", "m2"))


def test_the_optional_stribeck_nuisance_is_reported_apart(arm_env):
    r = ident.identify(arm_env, seed=0, duration=DURATION, stribeck=True)
    assert set(r.extra) == {"stribeck1", "stribeck_velocity1", "stribeck2", "stribeck_velocity2"}
    assert all(math.isfinite(v) and v >= 0 for v in r.extra.values())
    assert all(ident.STRIBECK[0] <= r.extra[f"stribeck_velocity{j}"] <= ident.STRIBECK[1] for j in (1, 2))
    assert json.loads(r.to_json())["extra"] == dict(r.extra)


def test_the_result_builds_a_model_based_agent(arm_env, arm_lsq):
    import agents

    agent = agents.make("nmpc", arm_env, model_params=arm_lsq.params)
    obs, _ = arm_env.reset(seed=0)
    u = agent.act(obs)
    assert np.all(np.isfinite(u))


def test_agents_make_takes_the_identification_or_its_json(arm_env, arm_lsq, tmp_path):
    """``identified=``: the params, the measured delay compensated (unless given) and the dead zone inverted; from
    the result or the JSON the CLI writes; not with model_params, not for another plant."""
    import agents

    path = tmp_path / "arm.json"
    path.write_text(arm_lsq.to_json())
    for given in (arm_lsq, str(path)):
        agent = agents.make("gnmpc", arm_env, identified=given)
        assert agent.model.params == arm_lsq.params and agent.dead_zone == pytest.approx(arm_lsq.dead_zone)
        assert agent.observer_tuning.delay_compensation == pytest.approx(arm_lsq.delay)
    assert (
        agents.make("gnmpc", arm_env, identified=arm_lsq, delay_compensation=0.0).observer_tuning.delay_compensation
        == 0
    )
    pid = agents.make("pid", arm_env, identified=arm_lsq)  # the dead zone only: PID has no model
    assert pid.dead_zone == pytest.approx(arm_lsq.dead_zone)
    with pytest.raises(ValueError, match="not both"):
        agents.make("nmpc", arm_env, identified=arm_lsq, model_params=arm_lsq.params)
    with pytest.raises(ValueError, match="'arm' plant, not 'pendulum'"):
        agents.make("nmpc", gym.make("nmpc_gym/InvertedPendulum-v0"), identified=str(path))
    with pytest.raises(ValueError, match="identified takes an IdentificationResult or the path of its JSON"):
        agents.make("nmpc", arm_env, identified=42)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"duration": 3.0}, "at least 8.0 s.*got 3.0"),
        ({"fields": ["mass"]}, r"unknown fields \['mass'\].*valid: \['m', 'l', 'b', 'g', 'u_limit'\]"),
        ({"fields": ["u_limit"]}, r"\['u_limit'\] are input limits"),
        ({"excitation": "chirp"}, r"excitation must be one of \['multisine', 'prbs'\], got 'chirp'"),
        ({"method": "rls"}, r"method must be one of \['lsq', 'regressor'\], got 'rls'"),
        ({"method": "regressor"}, "'regressor'.*for the arm, not 'pendulum'"),
        ({"amplitude": 25.0}, r"amplitude must be in \(0, u_max = \[20.0\]\], got 25.0"),
        ({"seed": -1}, "seed must be an integer >= 0, got -1"),
    ],
)
def test_bad_inputs_raise_with_the_value(kwargs, message):
    env = gym.make("nmpc_gym/InvertedPendulum-v0")
    with pytest.raises(ValueError, match=message):
        ident.identify(env, **kwargs)


def test_unsupported_plant_and_diverging_excitation_raise():
    with pytest.raises(ValueError, match="not supported for the 'vanderpol' plant"):
        ident.identify(gym.make("nmpc_gym/VanDerPol-v1"))
    with pytest.raises(ValueError, match=r"lost the setpoint at t = .*got \[60.0, 60.0\] N m peak"):
        ident.identify(gym.make("nmpc_gym/TwoLinkArm-v0"), amplitude=60.0, excitation="prbs", duration=8.0)
    with pytest.raises(ValueError, match="'regressor'.*fields"):
        ident.identify(gym.make("nmpc_gym/TwoLinkArm-v0"), method="regressor", fields=["m2"])


def test_cli_writes_the_json_and_rejects_bad_values(tmp_path, capsys):
    out = tmp_path / "model.json"
    code = cli.main(["--env", "nmpc_gym/InvertedPendulumRig-v0", "--seed", "2", "--duration", "8", "--out", str(out)])
    assert code == 0
    record = json.loads(out.read_text())
    assert record["seed"] == 2 and record["env_id"] == "nmpc_gym/InvertedPendulumRig-v0" and record["duration"] == 8
    assert ident.load(out).params.m > 0
    assert cli.main(["--env", "nmpc_gym/InvertedPendulum-v0", "--excitation", "chirp"]) == 2
    assert "chirp" in capsys.readouterr().err


def test_accuracy_table_rows():
    rows = cli.accuracy("nmpc_gym/InvertedPendulumRig-v0", [0], duration=8.0)
    assert {r["quantity"] for r in rows} == {"m", "b", "torque_gain", "dead_zone1", "delay"}
    assert all(r["seed"] == 0 and math.isfinite(r["error"]) for r in rows)
    text = cli.table(rows)
    assert "| m |" in text and "worst" in text

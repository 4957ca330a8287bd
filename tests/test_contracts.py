"""Contract holes closed: each test here failed before its fix."""

import copy
import csv
import datetime
import pickle

import gymnasium as gym
import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

import agents
import agents.dmc_core
import agents.disturbance
import agents.gnmpc
import agents.nlmpc
import agents.nmpc
import agents.pid
import agents.pidnmpc
import agents.qp
import nmpc_gym
import nmpc_gym.envs.base
from experiments.cli import evaluate_main
from nmpc_gym.dynamics import integrators
from nmpc_gym.evaluation.spec import EvalConfig, Variant
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.run_directory import config_columns

IDS = list(nmpc_gym.ENV_IDS)
PEND, VDP, ARM = IDS


# -- env -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("wrapped", [True, False])
def test_step_after_the_episode_ended_or_before_reset_asks_for_reset(wrapped):
    env = gym.make(VDP, duration=0.03)
    env = env if wrapped else env.unwrapped
    if not wrapped:  # gym.make's OrderEnforcing catches this one for wrapped envs
        with pytest.raises(gym.error.ResetNeeded, match=r"reset\(\)"):
            env.step(np.zeros(1))
    env.reset(seed=0)
    assert [env.step(np.zeros(1))[3] for _ in range(3)] == [False, False, True]
    with pytest.raises(gym.error.ResetNeeded, match=r"episode has ended.*reset\(\)"):
        env.step(np.zeros(1))
    env.reset(seed=1)
    env.step(np.zeros(1))  # a new episode steps again


def test_step_after_termination_asks_for_reset():
    env = gym.make(PEND, input_disturbance=1e5)
    env.reset(seed=0)
    terminated = False
    while not terminated:
        terminated = env.step(np.zeros(1))[2]
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(1))


@pytest.mark.parametrize(
    "action",
    [
        np.array([1 + 2j]),
        np.array(["1.0"]),
        np.array([b"1"]),
        np.array([np.datetime64("2026-01-01")]),
        ["a"],
        np.array([None]),
    ],
)
def test_actions_that_are_not_real_numbers_are_refused(action):
    env = gym.make(PEND)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        env.step(action)


def test_real_actions_of_any_numeric_dtype_are_accepted():
    """An int, float32 or list action of 1 N m is applied as the float64 [1.0]: the same step, bit for bit,
    and not the zero action's."""

    def first_step(a):
        env = gym.make(PEND)
        env.reset(seed=0)
        obs, reward, _, _, info = env.step(a)
        return obs, reward, info["state"]

    expected, zero = first_step(np.array([1.0])), first_step(np.zeros(1))
    assert not np.array_equal(expected[2], zero[2])  # 1 N m moves the pendulum differently from 0
    for a in (np.array([1], dtype=np.int64), np.array([1.0], dtype=np.float32), [1.0], [1], np.array([[1.0]])[0]):
        got = first_step(a)
        assert got[0].tobytes() == expected[0].tobytes() and got[1] == expected[1], a
        assert got[2].tobytes() == expected[2].tobytes(), a


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(dt=np.float32(0.02)),
        dict(duration=np.float32(2.0)),
        dict(disturbance_start=np.float64(0.5), input_disturbance=np.float32(1.0)),
        dict(preview=np.int64(10), substeps=np.int32(3)),
    ],
)
def test_numpy_scalars_are_accepted(kwargs):
    """A numpy scalar gives the same env as the Python number it holds (same episode, bit for bit)."""
    plain = {k: v.item() for k, v in kwargs.items()}
    episodes = []
    for kw in (kwargs, plain):
        env = gym.make(VDP, **kw)
        obs, _ = env.reset(seed=0)
        for _ in range(60):  # past disturbance_start = 0.5 s
            obs, reward, *_ = env.step(np.array([0.5]))
        episodes.append((obs, reward, env.unwrapped.dt, env.unwrapped.n_steps))
    assert episodes[0][2:] == episodes[1][2:]
    np.testing.assert_array_equal(episodes[0][0], episodes[1][0])
    assert episodes[0][1] == episodes[1][1]


def test_numpy_float32_dt_gives_the_same_episode_as_the_float():
    a = gym.make(VDP, dt=np.float32(0.02)).unwrapped
    b = gym.make(VDP, dt=float(np.float32(0.02))).unwrapped
    assert a.dt == float(np.float32(0.02)) and a.n_steps == b.n_steps == 300
    for env in (a, b):
        env.reset(seed=1)
    for _ in range(50):
        oa, ra, *_ = a.step(np.array([1.0]))
        ob, rb, *_ = b.step(np.array([1.0]))
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


def test_a_duration_that_cannot_be_tabulated_is_refused_at_make():
    with pytest.raises(ValueError, match=r"duration = 1e\+09 s.*samples.*cannot|can tabulate"):
        gym.make(PEND, duration=1e9)


@pytest.mark.parametrize(
    "reference,match",
    [
        (np.array([0.0, np.nan, 0.1]), "non-finite"),
        (np.array([0.0, np.inf]), "non-finite"),
        (np.zeros((10, 3)), r"shape \(n, 1\)"),
        (lambda t: np.array([np.nan]), "non-finite"),
        (lambda t: np.zeros(2), "1 value"),
        (lambda t: np.array([1e3]), "leaves the output limits"),
    ],
)
def test_bad_array_and_callable_references_are_refused_at_make(reference, match):
    with pytest.raises(ValueError, match=match):
        gym.make(PEND, reference=reference)  # not only at reset


# -- agents --------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [lambda o: o.astype(complex), lambda o: o.astype(str), lambda o: list(map(str, o))])
def test_observations_that_are_not_real_numbers_are_refused(bad):
    env = gym.make(PEND)
    obs, _ = env.reset(seed=0)
    agent = agents.make("nmpc", env)
    with pytest.raises(ValueError, match="real numbers"):
        agent.act(bad(obs))


@pytest.mark.parametrize(
    "name,options,match",
    [
        ("nmpc", dict(use_preview="no"), "use_preview must be True or False"),
        ("snmpc", dict(phi_trend=1), "phi_trend must be True or False"),
        ("pidnmpc", dict(adaptive="yes"), "adaptive must be True or False"),
        ("pid", dict(track_next=None), "track_next"),
        ("nmpc", dict(horizon=2.5), "horizon must be an integer"),
        ("nmpc", dict(substeps=0), "substeps"),
        ("dmc", dict(delta=-1.0), "delta must be > 0"),
        ("nmpc", dict(tuning=3), "tuning must be a DMCTuning"),
        ("nmpc", dict(tuning=agents.dmc_core.DMCTuning(), horizon=3), "not both"),
    ],
)
def test_every_config_is_validated(name, options, match):
    with pytest.raises(ValueError, match=match):
        agents.make(name, gym.make(PEND), **options)


@pytest.mark.parametrize(
    "build,match",
    [
        (lambda: agents.pid.PIDGains(kp=-1.0), r"kp must be a number >= 0"),
        (lambda: agents.pid.PIDGains(ki="a"), "ki must hold real numbers"),
        (lambda: agents.pid.PIDGains(kd=[[1.0]]), "kd must be a number >= 0 or one per channel"),
        (lambda: agents.nmpc.NMPCConfig(tuning=3), "tuning must be a DMCTuning"),
        (lambda: agents.nmpc.SnMPCConfig(limits=agents.dmc_core.DMCTuning()), "limits must be a LimitTuning"),
        (lambda: agents.pidnmpc.PIDnMPCConfig(pid=(1, 2, 3)), "pid must be a PIDGains"),
        (lambda: agents.nlmpc.RTIConfig(ocp=None), "ocp must be a OCPTuning"),
    ],
)
def test_configs_built_directly_are_validated_too(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_nested_tunings_can_be_given_whole_or_by_field():
    env = gym.make(PEND)
    a = agents.make("nmpc", env, horizon=30, disturbance_gain=0.0)
    b = agents.make(
        "nmpc",
        env,
        tuning=agents.dmc_core.DMCTuning(horizon=30),
        prediction=agents.nmpc.PredictionTuning(disturbance_gain=0.0),
    )
    assert a.tuning == b.tuning and a.prediction == b.prediction and a.tuning.horizon == 30
    assert "horizon" in agents.options_of("nmpc") and "kp" in agents.options_of("pidnmpc")


@pytest.mark.parametrize("name", ["nmpc", "snmpc", "pidnmpc", "pid", "dmc", "zero", "sac"])
def test_every_agent_pickles_and_deep_copies_and_the_copy_acts_the_same(name):
    env = gym.make(ARM, reference="irregular_fixed")
    agent = agents.make(name, env)
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(5):
        agent.act(obs)
    for clone_of in (lambda a: pickle.loads(pickle.dumps(a)), copy.deepcopy):
        clone = clone_of(agent)
        for _ in range(3):
            np.testing.assert_array_equal(clone.act(obs), agent.act(obs))


def test_a_box_qp_that_does_not_converge_has_its_own_reason():
    env = gym.make(PEND, reference="step_fixed")
    agent = agents.make("dmc", env)
    obs, _ = env.reset(seed=0)
    agent.reset()
    agent.act(obs)
    agent.core.law.H[:] = np.nan  # a broken QP: the constrained move cannot converge
    obs[2:] = 25.0  # far away: the unconstrained move would exceed the limits
    agent.act(obs)
    assert agent.last_info["fallback"] == "box-constrained QP did not converge"
    # the iteration limit itself (finite data): a non-convex H, outside the method's precondition, makes
    # the active-set iterations cycle until the limit
    A = np.random.default_rng(0).normal(size=(3, 3))
    lo, hi = -np.ones(3), np.ones(3)
    x, ok = agents.qp.box_qp(A + A.T, 10.0 * np.random.default_rng(1).normal(size=3), lo, hi, np.zeros(3))
    assert not ok and np.all(np.isfinite(x)) and np.all((lo <= x) & (x <= hi))
    H = A[:2, :2] + A[:2, :2].T
    assert np.linalg.eigvalsh(H).min() < 0
    agent.core.law.H[:] = H
    agent.act(obs)
    assert agent.last_info["fallback"] == "box-constrained QP did not converge"
    H = np.full((2, 2), np.nan)
    _, status = agents.dmc_core.constrained_first_move(H, np.ones(2), np.array([1e3, 1e3]), np.zeros(1), np.ones(1), 2)
    assert status == agents.qp.QP_FAILED


def compiled_signatures():
    """Number of compiled specialisations of every numba kernel the agents and envs use."""
    modules = [agents.dmc_core, agents.qp, agents.nmpc, agents.disturbance, agents.gnmpc, nmpc_gym.envs.base]
    kernels = [v for m in modules for v in vars(m).values() if isinstance(v, CPUDispatcher)]
    # every module's templates compiled per plant (the dynamics', the agents', the batched env's)
    kernels += [v for k in integrators._CACHE.values() for v in vars(k).values() if isinstance(v, CPUDispatcher)]
    return sum(len(d.signatures) for d in kernels)


@pytest.mark.parametrize("env_id", IDS)
def test_no_act_compiles_even_when_the_limits_first_bind(env_id):
    amplitude = 4.0 * np.asarray(gym.make(env_id).unwrapped.plant.references.amplitude)
    op = gym.make(env_id).unwrapped.task.operating_point
    env = gym.make(env_id, reference=lambda t: op + amplitude * np.sin(2 * np.pi * 1.5 * t), duration=2.0)
    for name in ("nmpc", "snmpc", "pidnmpc", "pid", "dmc", "gnmpc"):
        agent = agents.make(name, env)
        before = compiled_signatures()
        obs, _ = env.reset(seed=0)
        agent.reset()
        saturated, done = 0, False
        while not done:
            u = agent.act(obs)
            saturated += bool(np.any(np.abs(u) >= env.unwrapped.task.u_max))
            obs, _, term, trunc, _ = env.step(u)
            done = term or trunc
        assert saturated > 0, name  # the constrained paths ran
        assert compiled_signatures() == before, name


def test_negative_control_an_agent_built_without_warm_up_compiles_in_its_first_act():
    from example_plant import SPRING
    from numba import njit

    from nmpc_gym.envs.base import TrackingEnv
    from nmpc_gym.plants.base import Plant

    fresh = njit(cache=False)(
        SPRING.deriv.py_func.__wrapped__ if hasattr(SPRING.deriv.py_func, "__wrapped__") else SPRING.deriv.py_func
    )
    plant = Plant(**{**{f: getattr(SPRING, f) for f in SPRING.__dataclass_fields__}, "deriv": fresh})
    env = TrackingEnv(plant, reference="sine_fixed")
    task = env.task
    agent = agents.nmpc.make_nmpc(task.make_model(), task, agents.nmpc.NMPCConfig())  # no agents.make: cold
    before = compiled_signatures()
    obs, _ = env.reset(seed=0)
    agent.act(obs)
    assert compiled_signatures() > before


# -- harness -------------------------------------------------------------------------------------
def test_negative_seeds_are_refused_up_front(tmp_path, capsys):
    cfg = EvalConfig(envs=(VDP,), references=("step_fixed",), seeds=(-1,), variants=(Variant("pid"),), duration=0.1)
    with pytest.raises(ValueError, match=r"seeds must be integers >= 0.*\[-1\]"):
        evaluate(cfg, tmp_path / "run", agents.make)
    assert evaluate_main(["--envs", VDP, "--agents", "pid", "--seeds", "-1", "--out", str(tmp_path / "cli")]) == 2
    assert "seeds must be integers >= 0" in capsys.readouterr().err and not (tmp_path / "cli").exists()


def test_a_rerun_retries_failed_episodes(tmp_path):
    calls = {"fail": True}

    def factory(name, env, model_params=None, **options):
        agent = agents.make(name, env, model_params=model_params, **options)
        if calls["fail"]:

            def act(obs):
                raise RuntimeError("boom")

            agent.act = act
        return agent

    cfg = EvalConfig(envs=(VDP,), references=("step_fixed",), seeds=(0,), variants=(Variant("pid"),), duration=0.1)
    rows = evaluate(cfg, tmp_path / "run", factory)
    assert [r["failed"] for r in rows] == [True] and (tmp_path / "run" / "failures").is_dir()
    calls["fail"] = False
    rows = evaluate(cfg, tmp_path / "run", factory)
    assert [r["failed"] for r in rows] == [False]
    stored = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert [r["failed"] for r in stored] == ["False"]  # the failed row is gone, not duplicated


def test_metrics_columns_follow_the_plants_of_the_run(tmp_path):
    one = EvalConfig(envs=(VDP,), references=("step_fixed",), seeds=(0,), variants=(Variant("pid"),), duration=0.1)
    evaluate(one, tmp_path / "vdp", agents.make)
    header = next(csv.reader(open(tmp_path / "vdp" / "metrics.csv")))
    assert "rmse_0" in header and "rmse_1" not in header
    assert config_columns(one) == tuple(header)
    two = EvalConfig(envs=(VDP, ARM), references=("step_fixed",), seeds=(0,), variants=(Variant("pid"),), duration=0.1)
    assert "rmse_1" in config_columns(two) and "effort_1" in config_columns(two)


def test_the_writer_refuses_values_for_unknown_columns(tmp_path):
    from nmpc_gym.evaluation.run_directory import RunDirectory, RunDirectoryError

    cfg = EvalConfig(envs=(VDP,), references=("step_fixed",), seeds=(0,), variants=(Variant("pid"),), duration=0.1)
    rd = RunDirectory.open(tmp_path / "run", cfg)
    with pytest.raises(RunDirectoryError, match="rmse_1"):
        rd.write("k", {"variant": "pid", "rmse_1": 0.1}, None)


def test_datetime_is_not_mistaken_for_a_number():
    from nmpc_gym import validation

    with pytest.raises(ValueError, match="real number"):
        validation.real("dt", datetime.timedelta(seconds=1))


@pytest.mark.parametrize(
    "name,kwargs,options,match",
    [
        ("gnmpc", {}, dict(cost="task", du_weight=0.5), "du_weight=0.5 weights the tracking cost"),
        ("rti", {}, dict(du_weight="abc"), "du_weight must hold real numbers"),
        ("nmpc", {}, dict(limit_moves=5), "limit_moves must be a sequence"),
        ("pid", dict(preview=0), dict(track_next=True), "needs preview >= 1"),
    ],
)
def test_more_option_holes(name, kwargs, options, match):
    with pytest.raises(ValueError, match=match):
        agents.make(name, gym.make(PEND, **kwargs), **options)


def test_a_shipped_env_refuses_another_plant():
    from nmpc_gym.plants import VANDERPOL

    with pytest.raises(ValueError, match="simulates the 'pendulum' plant"):
        gym.make(PEND, plant=VANDERPOL)


def test_agent_labels_that_collide_in_file_names_are_refused(tmp_path):
    cfg = EvalConfig(
        envs=(VDP,),
        references=("step_fixed",),
        seeds=(0,),
        duration=0.1,
        variants=(Variant("pid", label="a b"), Variant("pid", label="a_b")),
    )
    with pytest.raises(ValueError, match="collide in the episode file names"):
        evaluate(cfg, tmp_path / "run", agents.make)

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import nmpc_gym
from nmpc_gym.plants import ArmParams, PendulumParams
from nmpc_gym.plants.arm_pinocchio import arm_urdf

IDS = list(nmpc_gym.ENV_IDS)
PEND, VDP, ARM = IDS
CHECKED = IDS + list(nmpc_gym.RIG_IDS)  # both checkers also pass on the rig ids
# The only warnings we accept, both from the checkers' advice for RL: actions are in physical units
# (N m) and float64 so that MPC agents and the plant agree to machine precision (see README).
ACCEPTED = ("symmetric and normalized", "dtype float64")


def rollout(env, seed, n=120):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(123)
    for _ in range(n):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape) * env.action_space.high)
        out += [obs, np.array([reward]), info["state"]]
        if term or trunc:
            break
    return np.concatenate(out)


def test_registered_ids():
    assert all(i in gym.registry for i in IDS)
    env = gym.make("nmpc_gym:nmpc_gym/TwoLinkArm-v0")
    assert env.unwrapped.task.nu == 2


@pytest.mark.parametrize("env_id", CHECKED)
def test_gymnasium_checker(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert all(any(a in str(w.message) for a in ACCEPTED) for w in caught), [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", CHECKED)
def test_sb3_checker(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(gym.make(env_id), warn=True)
    assert all(any(a in str(w.message) for a in ACCEPTED) for w in caught), [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("reference", ["random", "irregular_fixed"])
def test_same_seed_same_episode_bit_for_bit(env_id, reference):
    kw = dict(reference=reference, measurement_noise=0.01)
    a = rollout(gym.make(env_id, **kw), seed=7)
    b = rollout(gym.make(env_id, **kw), seed=7)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != rollout(gym.make(env_id, **kw), seed=8).tobytes()


@pytest.mark.parametrize("env_id", IDS)
def test_observation_layout_info_and_task(env_id):
    env = gym.make(env_id, reference="irregular_fixed", preview=7)
    task = env.unwrapped.task
    obs, info = env.reset(seed=0)
    assert obs.shape == (task.obs_dim,) == env.observation_space.shape
    x, ref = task.split(obs)
    np.testing.assert_array_equal(x, info["state"])
    np.testing.assert_array_equal(ref[0], info["reference"])
    obs2, reward, term, trunc, info2 = env.step(np.zeros(task.nu))
    np.testing.assert_array_equal(task.split(obs2)[1][0], ref[1])  # the preview moves by one sample
    assert info2["time"] == pytest.approx(task.dt)
    np.testing.assert_array_equal(info2["output"], info2["state"][task.output_index])
    e = info2["output"] - info2["reference"]
    assert reward == pytest.approx(-np.sum(task.output_weights * e**2))
    assert info2["stage_cost"] == -reward
    assert env.unwrapped.params is task.params
    for key in ("state", "output", "reference"):  # fresh arrays, never views of env internals
        info2[key][...] = 1e3
    assert not np.any(env.unwrapped._x == 1e3)


@pytest.mark.parametrize("env_id", IDS)
def test_duration_truncates(env_id):
    env = gym.make(env_id, duration=0.05)
    env.reset(seed=0)
    flags = [env.step(np.zeros(env.action_space.shape))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    nu = env.action_space.shape[0]
    with pytest.raises(ValueError, match=rf"shape \({nu},\)"):
        env.step(np.zeros(nu + 1))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(nu, np.nan))
    _, _, _, _, info = env.step(np.full(nu, 1e6))
    assert info["saturated"]


@pytest.mark.filterwarnings("ignore:.*render_mode='ascii'")  # Gymnasium's own warning before our error
@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(reference="nope"), "valid names"),
        (dict(dt=0.0), "dt"),
        (dict(dt=-0.01), "dt"),
        (dict(preview=-1), "preview"),
        (dict(duration=0.0), "duration"),
        (dict(render_mode="ascii"), "render_mode"),
        (dict(measurement_noise=-1.0), "measurement_noise"),
        (dict(initial_state_range=[1.0]), "initial_state_range"),
        (dict(params=ArmParams()), "PendulumParams"),
        (dict(substeps=0), "substeps"),
        (dict(input_disturbance=[1.0, 2.0]), "input_disturbance"),
    ],
)
def test_bad_kwargs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        env = gym.make("nmpc_gym/InvertedPendulum-v0", **kwargs)
        env.reset(seed=0)


def test_unknown_reference_fails_at_make():
    valid = (
        r"valid names: \['step', 'sine', 'irregular', 'random', 'step_fixed', 'sine_fixed', 'irregular_fixed', "
        r"'chirp', 'circle', 'figure8'\]"
    )
    with pytest.raises(ValueError, match=valid):
        gym.make("nmpc_gym/TwoLinkArm-v0", reference="spiral")


def test_bad_reset_options_and_reference_out_of_bounds():
    env = gym.make("nmpc_gym/InvertedPendulum-v0")
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"x0": 1})
    with pytest.raises(ValueError, match="outside the state limits"):
        env.reset(options={"initial_state": [1e3, 0.0]})
    with pytest.raises(ValueError, match="leaves the output limits"):
        gym.make("nmpc_gym/InvertedPendulum-v0", reference=lambda t: np.array([1e3])).reset(seed=0)


@pytest.mark.parametrize("env_id", IDS)
def test_divergence_terminates_without_non_finite_values(env_id):
    env = gym.make(env_id, input_disturbance=1e5)
    obs, _ = env.reset(seed=0)
    for _ in range(600):
        obs, reward, term, trunc, info = env.step(np.zeros(env.action_space.shape))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward) and env.observation_space.contains(obs)
        if term:
            break
    assert term and info["diverged"]


def test_mismatched_params_and_initial_state_option():
    p = dataclasses.replace(PendulumParams(), m=1.2)
    env = gym.make("nmpc_gym/InvertedPendulum-v0", params=p)
    assert env.unwrapped.task.params.m == 1.2
    obs, info = env.reset(seed=0, options={"initial_state": [0.1, 0.0]})
    np.testing.assert_array_equal(info["state"], [0.1, 0.0])


def test_input_disturbance_starts_on_time():
    base = gym.make("nmpc_gym/VanDerPol-v1", disturbance_start=0.05, initial_state_range=0.0)
    dist = gym.make("nmpc_gym/VanDerPol-v1", input_disturbance=2.0, disturbance_start=0.05, initial_state_range=0.0)
    xa = [base.reset(seed=0)[1]["state"]] + [base.step(np.zeros(1))[4]["state"] for _ in range(8)]
    xb = [dist.reset(seed=0)[1]["state"]] + [dist.step(np.zeros(1))[4]["state"] for _ in range(8)]
    np.testing.assert_array_equal(xa[:6], xb[:6])
    assert not np.array_equal(xa[6], xb[6])


def test_arm_paths_and_user_urdf(tmp_path):
    env = gym.make("nmpc_gym/TwoLinkArm-v0", reference="circle")
    env.reset(seed=0)
    u = env.unwrapped
    from nmpc_gym.plants.arm import PATH_CENTRE_Q, forward_kinematics

    _, ee = forward_kinematics(u._ref.reshape(-1, 2), u.params)
    _, centre = forward_kinematics(np.array(PATH_CENTRE_Q), u.params)
    np.testing.assert_allclose(np.linalg.norm(ee - centre, axis=1), 0.2, atol=1e-9)
    env8 = gym.make("nmpc_gym/TwoLinkArm-v0", reference="figure8")
    env8.reset(seed=0)
    _, ee = forward_kinematics(env8.unwrapped._ref.reshape(-1, 2), u.params)
    w = 2 * np.pi / 4.0 * env8.unwrapped.dt * np.arange(len(ee))  # period 4 s, half-width 0.2 m
    np.testing.assert_allclose(ee - centre, 0.2 * np.stack([np.sin(w), np.sin(w) * np.cos(w)], axis=1), atol=1e-9)
    p = dataclasses.replace(ArmParams(), l1=0.3, l2=0.25, lc1=0.15, lc2=0.12, m2=0.4, I1=0.01, I2=0.003)
    path = tmp_path / "lab_arm.urdf"
    path.write_text(arm_urdf(p))
    env = gym.make("nmpc_gym/TwoLinkArm-v0", urdf=path, reference="step_fixed")
    assert env.unwrapped.params == p
    env.reset(seed=0)
    env.step(np.zeros(2))


# What each plant's drawing (nmpc_gym/plants/*.py, _draw) paints, by colour, and how many pixels of it are
# visible at reset (seed 0) with the reference held 1 rad (1 for Van der Pol) off the operating point, where
# nothing hides it (at the operating point the pendulum and the arm cover their reference entirely)
REFERENCE_COLOUR = (170, 210, 250)
DRAWN = {
    PEND: {
        "reference": (REFERENCE_COLOUR, 921),
        "rod": ((40, 60, 90), 1252),
        "bob": ((200, 60, 40), 474),
        "pivot": ((0, 0, 0), 120),
    },
    VDP: {
        "reference": (REFERENCE_COLOUR, 210),
        "rail": ((120, 120, 120), 686),
        "mass": ((200, 60, 40), 552),
        "velocity bar": ((40, 60, 90), 16),
    },
    ARM: {
        "reference": (REFERENCE_COLOUR, 700),
        "links": ((40, 60, 90), 1116),
        "end effector": ((200, 60, 40), 154),
        "base": ((0, 0, 0), 148),
    },
}


def render_off_reference(env_id, offset):
    op = np.array(gym.make(env_id).unwrapped.task.plant.references.operating_point)
    env = gym.make(env_id, render_mode="rgb_array", reference=lambda t: op + offset)
    env.reset(seed=0)
    return env.render()


@pytest.mark.parametrize("env_id", IDS)
def test_render_rgb_array(env_id):
    frame = render_off_reference(env_id, 1.0)
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    colours, counts = np.unique(frame.reshape(-1, 3), axis=0, return_counts=True)
    visible = {tuple(int(v) for v in c): int(n) for c, n in zip(colours, counts, strict=True)}
    # every element is there with at least half its measured pixels, and nothing else but the background
    for element, (colour, measured) in DRAWN[env_id].items():
        assert visible.get(colour, 0) >= 0.5 * measured, (element, colour, visible)
    assert set(visible) == {(255, 255, 255)} | {c for c, _ in DRAWN[env_id].values()}, visible
    # the reference is drawn where the reference is: another reference value moves its pixels
    other = render_off_reference(env_id, -1.0)
    here, there = (np.all(f == REFERENCE_COLOUR, axis=-1) for f in (frame, other))
    assert (here & there).sum() < 0.5 * here.sum(), ((here & there).sum(), here.sum())


def test_render_human_with_pygame_shows_the_rgb_frame():
    pygame = pytest.importorskip("pygame")
    human = gym.make("nmpc_gym/TwoLinkArm-v0", render_mode="human", reference="irregular_fixed")
    rgb = gym.make("nmpc_gym/TwoLinkArm-v0", render_mode="rgb_array", reference="irregular_fixed")
    for env in (human, rgb):
        env.reset(seed=0)
        env.step(np.array([30.0, -10.0]))
    shown = np.transpose(pygame.surfarray.array3d(pygame.display.get_surface()), (1, 0, 2))
    np.testing.assert_array_equal(shown, rgb.render())  # the window shows exactly the rgb_array frame
    assert human.unwrapped._window is not None
    human.close()
    assert human.unwrapped._window is None and not pygame.display.get_init()


@pytest.mark.parametrize("env_id", IDS)
def test_make_vec(env_id):
    envs = gym.make_vec(env_id, num_envs=2, reference="irregular_fixed")
    obs, _ = envs.reset(seed=3)
    assert obs.shape == (2,) + gym.make(env_id).observation_space.shape
    obs, rew, term, trunc, info = envs.step(np.zeros((2,) + envs.single_action_space.shape))
    assert np.all(np.isfinite(obs)) and rew.shape == (2,)
    envs.close()


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|dtype float64)")  # the accepted two (above)
def test_domain_randomisation_draws_the_true_plant_per_reset_from_the_seed():
    kw = dict(randomize={"m2": (0.7, 1.3), "b1": (0.5, 2.0)}, reference="step_fixed")
    env = gym.make("nmpc_gym/TwoLinkArm-v0", **kw)
    nominal = env.unwrapped.task.params
    draws = []
    for seed in (0, 1, 0):
        _, info = env.reset(seed=seed)
        p = env.unwrapped.params
        assert info["params"] == dataclasses.asdict(p) and env.unwrapped.task.params is nominal  # agents: nominal
        assert 0.7 <= p.m2 / nominal.m2 <= 1.3 and 0.5 <= p.b1 / nominal.b1 <= 2.0 and p.m1 == nominal.m1
        draws.append((p.m2, p.b1))
    assert draws[0] == draws[2] and draws[0] != draws[1]
    # the drawn plant is the one simulated: the same torques move the arm differently than the nominal plant
    env_nominal = gym.make("nmpc_gym/TwoLinkArm-v0", reference="step_fixed")
    a = rollout(gym.make("nmpc_gym/TwoLinkArm-v0", **kw), seed=1)
    b = rollout(env_nominal, seed=1)
    assert a.shape == b.shape and not np.array_equal(a, b)
    check_env(gym.make("nmpc_gym/InvertedPendulum-v0", randomize={"m": (0.5, 1.5)}).unwrapped)


def test_randomisation_works_with_a_user_urdf(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(arm_urdf(dataclasses.replace(ArmParams(), l1=0.4, lc1=0.2, m2=0.5)))
    env = gym.make("nmpc_gym/TwoLinkArm-v0", urdf=path, randomize={"m2": (0.5, 1.5), "fc1": (0.0 + 1e-3, 2.0)})
    _, info = env.reset(seed=3)
    assert info["params"]["l1"] == 0.4 and info["params"]["m2"] != 0.5
    env.step(np.zeros(2))


@pytest.mark.parametrize(
    "randomize,match",
    [
        ({"mass": (0.9, 1.1)}, r"unknown PendulumParams field 'mass'; valid: \['m', 'l'"),
        ({"u_limit": (0.9, 1.1)}, "action space"),
        ({"m": (1.2, 0.8)}, "low <= high"),
        ({"m": (0.0, 1.0)}, "> 0"),
        ({"m": 1.1}, r"\(low, high\)"),
        (["m"], "must map params fields"),
    ],
)
def test_bad_randomize_arguments(randomize, match):
    with pytest.raises(ValueError, match=match):
        gym.make("nmpc_gym/InvertedPendulum-v0", randomize=randomize)


def test_reference_mixture_draws_named_references_with_their_weights():
    env = gym.make(
        "nmpc_gym/TwoLinkArm-v0", reference={"step_fixed": 1.0, "sine_fixed": 0.0, "figure8": 3.0}, duration=0.05
    )
    names = [env.reset(seed=s)[1]["reference_name"] for s in range(200)]
    assert set(names) == {"step_fixed", "figure8"} and 0.65 < names.count("figure8") / 200 < 0.85
    assert names[:5] == [env.reset(seed=s)[1]["reference_name"] for s in range(5)]  # from the seed
    with pytest.raises(ValueError, match=r"unknown names \['spiral'\]"):
        gym.make("nmpc_gym/TwoLinkArm-v0", reference={"step_fixed": 1.0, "spiral": 1.0})
    with pytest.raises(ValueError, match="weight > 0"):
        gym.make("nmpc_gym/TwoLinkArm-v0", reference={"step_fixed": 0.0})


@pytest.mark.parametrize("env_id", ["nmpc_gym/InvertedPendulum-v0", "nmpc_gym/TwoLinkArm-v0"])
def test_latency_applies_each_input_later_on_the_integration_sub_steps(env_id):
    nu = gym.make(env_id).action_space.shape[0]
    U = np.random.default_rng(0).uniform(-1, 1, (40, nu)) * 15

    def states(latency, shift=0):
        env = gym.make(env_id, latency=latency, reference="step_fixed")
        env.reset(seed=0)
        return np.array([env.step(U[k - shift] if k >= shift else np.zeros(nu))[4]["state"] for k in range(40)])

    zero = states(0.0)
    assert states(1e-9).tobytes() == zero.tobytes()  # below half a sub-step: exactly no latency
    assert states(0.01).tobytes() == states(0.0, shift=1).tobytes()  # one period: the input one period later
    assert states(0.02).tobytes() == states(0.0, shift=2).tobytes()
    half = states(0.005)  # one of the two sub-steps with the previous input
    assert not np.array_equal(half, zero) and not np.array_equal(half, states(0.01))
    with pytest.raises(ValueError, match="latency"):
        gym.make(env_id, latency=-0.001)


def fine_states(f, x0, switches, n_periods, dt_us=10_000, hf_us=50):
    """An independent reference of a latency: the states at the ends of ``n_periods`` periods of dt_us [us] of
    dx/dt = f(x, u) integrated by plain RK4 with steps of at most hf_us [us] (h / 100 for a 5 ms sub-step),
    each input of ``switches`` [(time [us], input)] held from its time on (zero before the first one). Times in
    whole microseconds, so the switching instants are exact."""
    inputs = dict(switches)
    marks = sorted({t for t, _ in switches} | {k * dt_us for k in range(n_periods + 1)})
    x, u, out = np.array(x0, float), np.zeros(len(switches[0][1])), []
    for a, b in zip(marks[:-1], marks[1:], strict=True):
        u = np.asarray(inputs.get(a, u), float)
        n = -(-(b - a) // hf_us)
        hs = (b - a) * 1e-6 / n
        for _ in range(n):
            k1 = f(x, u)
            k2 = f(x + 0.5 * hs * k1, u)
            k3 = f(x + 0.5 * hs * k2, u)
            k4 = f(x + hs * k3, u)
            x = x + hs / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if b % dt_us == 0:
            out.append(x)
    return np.array(out)


def derivative(env):
    """dx/dt of the env's plant of truth: the compiled model's f, or Pinocchio's ABA (with the friction)."""
    truth = env.unwrapped._simulator
    if hasattr(truth, "acceleration"):
        return lambda x, u: np.concatenate((x[2:], truth.acceleration(x[:2], x[2:], u)))
    return truth.f


# The arm without its Coulomb friction: its smooth tanh(v / 0.05) makes RK4 at the 5 ms sub-step accurate to
# only 1.4e-3 with these inputs at any latency (0 included; measured), which would hide the timing under test.
# Measured agreement at latency 0.002: 1.6e-10 (pendulum), 1.0e-6 (arm); rounded to 0 or 0.005 s: 0.03 / 0.43
# and 0.045 / 0.64.
@pytest.mark.parametrize(
    "env_id,kw,tol", [(PEND, {}, 1e-9), (ARM, {"params": ArmParams(fc1=0.0, fc2=0.0)}, 3e-6)], ids=["pend", "arm"]
)
def test_an_off_grid_latency_is_exact_against_a_fine_step_reference(env_id, kw, tol):
    nu = gym.make(env_id).action_space.shape[0]
    U = np.random.default_rng(0).uniform(-1, 1, (40, nu)) * 15

    def states(latency):
        env = gym.make(env_id, latency=latency, reference="step_fixed", **kw)
        x0 = env.reset(seed=0)[1]["state"]
        return env, x0, np.array([env.step(U[k])[4]["state"] for k in range(40)])

    env, x0, late = states(0.002)
    assert type(env.unwrapped._simulator).__name__ == ("PinocchioArm" if env_id == ARM else "Model")
    ref = fine_states(derivative(env), x0, [(k * 10_000 + 2_000, U[k]) for k in range(40)], 40)
    assert np.abs(late - ref).max() <= tol
    for rounded in (0.0, 0.005):  # what the rounding to the 5 ms sub-steps gave: far off
        assert np.abs(states(rounded)[2] - ref).max() > 1e4 * tol


@pytest.mark.parametrize("env_id", [PEND, ARM])
def test_a_latency_between_sub_steps_is_neither_neighbour(env_id):
    """Negative control of the former rounding to the sub-steps, under which 0.002 s was 0 and 0.0026 s 5 ms."""
    nu = gym.make(env_id).action_space.shape[0]
    U = np.random.default_rng(1).uniform(-1, 1, (20, nu)) * 15

    def states(latency):
        env = gym.make(env_id, latency=latency, reference="step_fixed")
        env.reset(seed=0)
        return np.array([env.step(U[k])[4]["state"] for k in range(20)])

    zero, sub = states(0.0), states(0.005)
    for latency in (0.002, 0.0026):
        late = states(latency)
        assert np.abs(late - zero).max() > 1e-4 and np.abs(late - sub).max() > 1e-4, latency


@pytest.mark.parametrize("env_id", [PEND, ARM])
def test_an_on_grid_latency_keeps_the_sub_steps_arithmetic(env_id):
    """Whole numbers of sub-steps (within 1e-9 relative) are integrated as before exact latencies: every sub-step
    one RK4 step of the truth's one-step simulator, with the input due at its start; bit for bit."""
    nu = gym.make(env_id).action_space.shape[0]
    U = np.random.default_rng(2).uniform(-1, 1, (30, nu)) * 15
    for latency, d in ((0.005, 1), (0.005 * (1 + 1e-12), 1), (0.01, 2), (0.015, 3), (0.02, 4)):
        env = gym.make(env_id, latency=latency, reference="step_fixed").unwrapped
        x = env.reset(seed=0)[1]["state"]
        piece = env._make_simulator(env._h, 1)
        for k in range(30):
            state = env.step(U[k])[4]["state"]
            for s in range(2 * k, 2 * k + 2):
                x = piece.step(x, (U[(s - d) // 2] if s >= d else np.zeros(nu)) + 0.0)
            assert state.tobytes() == x.tobytes(), (latency, k)


def test_set_latency_off_the_sub_steps_keeps_overtaken_inputs_unapplied():
    """Per-step latencies off the 5 ms sub-steps: input 10 (due at 23.7 ms) is overtaken by -10 (due at 11.3 ms)
    and never applied; 5 and -5 switch twice inside one sub-step (31.2 and 31.4 ms). Against the fine-step
    reference of exactly that schedule (measured 1.5e-11), and not the one that applies 10 from 23.7 ms."""
    env = gym.make(VDP, reference="step_fixed").unwrapped
    x0 = env.reset(seed=0)[1]["state"]
    plan = [(0.0237, 10.0), (0.0013, -10.0), (0.0112, 5.0), (0.0014, -5.0)]
    plan += [(0.0037, u) for u in np.random.default_rng(3).uniform(-10, 10, 6)]
    states = []
    for k, (latency, u) in enumerate(plan):
        env.set_latency(latency)
        states.append(env.step(np.array([u]))[4]["state"])
        assert env.held_input[0] != 10.0
        if k == 1:
            assert env.held_input[0] == -10.0 and env.queued_inputs == 0  # the overtaken input is dropped, not pending
    switches = [(k * 10_000 + round(latency * 1e6), np.array([u])) for k, (latency, u) in enumerate(plan) if k]
    ref = fine_states(derivative(env), x0, switches, len(plan))
    assert np.abs(np.array(states) - ref).max() <= 1e-9
    applied = fine_states(derivative(env), x0, sorted([(23_700, np.array([10.0])), *switches[1:]]), len(plan))
    assert np.abs(np.array(states) - applied).max() > 1e-4


def test_a_truth_without_advance_steps_one_step_simulators_per_size():
    """A user plant's truth with only step(x, u): the split sub-step is stepped by its simulators of one RK4 step
    of each size (built once each), the same numbers as the compiled model's advance()."""
    from example_plant import SPRING

    from nmpc_gym.dynamics import Model
    from nmpc_gym.envs import TrackingEnv

    class StepOnly:
        def __init__(self, params, dt, substeps):
            self.model = Model(SPRING, params, dt, substeps)

        def step(self, x, u):
            return self.model.step(x, u)

    U = np.random.default_rng(4).uniform(-10, 10, (20, 1))
    runs = []
    for plant in (SPRING, dataclasses.replace(SPRING, true_dynamics=StepOnly)):
        env = TrackingEnv(plant, latency=0.0013, reference="step_fixed")
        env.reset(seed=0)
        runs.append(np.array([env.step(u)[4]["state"] for u in U]))
    assert isinstance(env._simulator, StepOnly) and len(env._pieces) == 3 and env._h in env._pieces  # f h, (1-f) h, h
    assert runs[0].tobytes() == runs[1].tobytes()


def test_an_overtaken_input_is_never_applied():
    env = gym.make("nmpc_gym/VanDerPol-v1", reference="step_fixed", initial_state_range=0.0).unwrapped
    env.reset(seed=0)
    env.set_latency(0.025)  # due 2.5 periods later ...
    env.step(np.array([10.0]))
    env.set_latency(0.0)  # ... but the next input applies at once and replaces it
    env.step(np.array([-10.0]))
    for _ in range(3):
        env.step(np.array([-10.0]))
        assert env.held_input[0] == -10.0


def test_randomisation_keeps_a_seeds_start_and_reference():
    """The params are drawn last, so a plant sweep compares agents on the same references."""
    base = gym.make("nmpc_gym/VanDerPol-v1", reference="sine", duration=1.0)
    randomized = gym.make("nmpc_gym/VanDerPol-v1", reference="sine", duration=1.0, randomize={"mu": (0.7, 0.7)})
    for seed in (0, 1):
        o1, i1 = base.reset(seed=seed)
        o2, i2 = randomized.reset(seed=seed)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(base.unwrapped._ref, randomized.unwrapped._ref)
        assert i2["params"]["mu"] == pytest.approx(0.7) and i1["params"]["mu"] == 1.0


# sha256 of VanDerPol-v0's observations and rewards under PID, references sine/irregular/random/step, seeds 0
# and 1 (v0_digest), computed on the code before v1 was registered
V0_DIGEST = "82071dda4c4b245a76cdcf03835c27520175605e7dfeb9a0258888ca8c815992"


def v0_digest() -> str:
    import hashlib

    import agents

    h = hashlib.sha256()
    for ref in ("sine", "irregular", "random", "step"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "a newer version exists"
            env = gym.make("nmpc_gym/VanDerPol-v0", reference=ref)
        pid = agents.make("pid", env)
        for seed in (0, 1):
            obs, _ = env.reset(seed=seed)
            pid.reset(seed=seed)
            h.update(obs.tobytes())
            done = False
            while not done:
                obs, r, term, trunc, _ = env.step(pid.act(obs))
                h.update(obs.tobytes())
                h.update(np.float64(r).tobytes())
                done = term or trunc
    return h.hexdigest()


def test_vanderpol_v0_is_unchanged_bit_for_bit():
    env = gym.make("nmpc_gym/VanDerPol-v0")
    assert env.observation_space.shape == (2 + 51,)
    assert v0_digest() == V0_DIGEST


def test_vanderpol_v0_warns_that_v1_exists():
    with pytest.warns(DeprecationWarning, match="v1"):
        gym.make("nmpc_gym/VanDerPol-v0")


@pytest.mark.parametrize("reference", ["sine", "random"])
def test_vanderpol_v1_is_v0_with_a_1s_preview(reference):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        v0 = gym.make("nmpc_gym/VanDerPol-v0", reference=reference)
    v1 = gym.make("nmpc_gym/VanDerPol-v1", reference=reference)
    assert v1.unwrapped.task.preview == 100 and v1.observation_space.shape == (2 + 101,)
    assert "nmpc_gym/VanDerPol-v1" in nmpc_gym.ENV_IDS and "nmpc_gym/VanDerPol-v0" in nmpc_gym.OLD_ENV_IDS
    o0, _ = v0.reset(seed=3)
    o1, _ = v1.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(200):  # the same episode: v0's observation is v1's with the preview cut at 50 samples
        np.testing.assert_array_equal(o1[: 2 + 51], o0)
        u = rng.uniform(-10, 10, size=1)
        o0, r0, *_ = v0.step(u)
        o1, r1, *_ = v1.step(u)
        assert r0 == r1
    same = gym.make("nmpc_gym/VanDerPol-v1", reference=reference, preview=50)
    np.testing.assert_array_equal(same.reset(seed=3)[0], v0.reset(seed=3)[0])
    batch = gym.make_vec("nmpc_gym/VanDerPol-v1", num_envs=2, reference=reference)
    assert batch.single_observation_space.shape == (2 + 101,)


@pytest.mark.parametrize("env_id", [PEND, VDP, "nmpc_gym/TwoLinkArm-v0"])
def test_the_compiled_steps_latency_is_the_reference_schedule_bit_for_bit(env_id):
    """The compiled step (its queue of due times on the sub-step grid) against the independent per-step Python
    schedule of tests/reference_latency.py: constant latencies on and off the sub-steps, longer than a period, and a
    latency changed every step (inputs overtaken), bit for bit; the same schedule with the latency's fraction
    dropped differs (the negative control)."""
    from reference_latency import LatencySchedule

    kw = {"dynamics": "compiled"} if "Arm" in env_id else {}
    rng = np.random.default_rng(5)
    for latencies in ([0.0137] * 40, [0.02] * 40, [0.0734] * 40, list(rng.uniform(0.0, 0.03, 40))):
        env = gym.make(env_id, reference="sine", **kw).unwrapped
        x0 = env.reset(seed=1)[1]["state"]
        ref = LatencySchedule(env.plant, env.params, env.dt, env.task.substeps, x0)
        coarse = LatencySchedule(env.plant, env.params, env.dt, env.task.substeps, x0)
        U = rng.uniform(-1, 1, (len(latencies), env.task.nu)) * env.task.u_max * 0.5
        same, close = True, True
        for u, latency in zip(U, latencies, strict=True):
            env.set_latency(latency)
            state = env.step(u)[4]["state"]
            same &= state.tobytes() == ref.step(u, latency).tobytes()
            close &= coarse.step(u, round(latency / ref.h) * ref.h).tobytes() == state.tobytes()
        assert same, latencies[0]
        assert not close or latencies[0] == 0.02, latencies[0]

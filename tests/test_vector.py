"""The native batched envs (nmpc_gym.envs.vector): env i of a batch is the single env seeded seed + i, bit for
bit (against single envs and Gymnasium's own SyncVectorEnv over them), the arm's batch against Pinocchio, the
Gymnasium vector API, the SB3 adapter against DummyVecEnv, and every bad input."""

import dataclasses
import functools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.performance import benchmark_vector_step
from gymnasium.vector import AutoresetMode

import nmpc_gym
from example_plant import SPRING
from nmpc_gym.envs import TrackingEnv, TrackingVectorEnv
from nmpc_gym.plants import PendulumParams

OWN_ID = "example/CubicSpring-v0"
if OWN_ID not in gym.registry:
    nmpc_gym.register_plant_env(OWN_ID, SPRING)
IDS = [*nmpc_gym.ENV_IDS, OWN_ID]
ARM = "nmpc_gym/TwoLinkArm-v0"


def compiled(env_id, **kw):
    """The options under which the single env steps the same compiled dynamics as the batch."""
    return {"dynamics": "compiled", **kw} if env_id == ARM else kw


def actions(env, n_steps, seed=0, scale=1.3):
    """Random actions past the limits (saturation is part of what is compared)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-scale, scale, (n_steps, *env.action_space.shape)) * env.single_action_space.high


def compare_with_sync(env_id, n_envs=3, n_steps=90, mode="next_step", seed=11, **kw):
    """Step the native batch and SyncVectorEnv over single envs with the same actions: everything equal."""
    native = gym.make_vec(env_id, num_envs=n_envs, autoreset_mode=mode, **kw)
    sync = gym.make_vec(
        env_id,
        num_envs=n_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode[mode.upper()]},
        **kw,
    )
    assert isinstance(native.unwrapped, TrackingVectorEnv)
    assert data_equivalence(native.reset(seed=seed), sync.reset(seed=seed), exact=True)
    ended = 0
    for t, a in enumerate(actions(native, n_steps)):
        out, ref = native.step(a), sync.step(a)
        assert data_equivalence(out, ref, exact=True), f"step {t} differs"
        ended += int(np.sum(out[2] | out[3]))
    return ended


CASES = {
    "family": {"reference": "sine"},
    "mixture": {"reference": {"step": 1.0, "random": 2.0, "irregular": 1.0}},
    "noise_disturbance": {
        "reference": "random",
        "measurement_noise": 0.02,
        "input_disturbance": 0.3,
        "disturbance_start": 0.1,
    },
    "latency": {"reference": "step", "latency": 0.013},
    "randomize": {"reference": "irregular", "randomize": "mismatch"},
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("env_id", IDS)
def test_batch_equals_sync_vector_env_bit_for_bit(env_id, case):
    kw = dict(CASES[case])
    if kw.get("randomize") == "mismatch":
        field = gym.make(env_id).unwrapped.plant.mismatch_field
        kw["randomize"] = {field: (0.7, 1.3)}
    # 0.3 s episodes: every env ends and resets twice within the 90 steps compared
    assert compare_with_sync(env_id, **compiled(env_id, duration=0.3, **kw)) >= 6


@pytest.mark.parametrize("latency", [0.002, 0.013, 0.0125, 0.0213, 0.005, 0.01, 0.02])
@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_batch_latency_between_sub_steps_equals_the_single_env(env_id, latency):
    """Off the 5 ms sub-steps the kernel splits the sub-step of each switch as the single env does, bit for bit
    (0.0125 and 0.0213: a whole period plus a fraction, the ring's oldest input; 0.005 ... 0.02: no split)."""
    assert compare_with_sync(env_id, **compiled(env_id, duration=0.3, reference="step", latency=latency)) >= 6


def test_arm_batch_against_pinocchio_with_a_latency_between_sub_steps():
    """The compiled batch against the single env's Pinocchio truth with 13 ms of latency (measured 8.9e-15 over 1 s)."""
    kw = {"duration": 1.0, "reference": "sine", "latency": 0.013}
    batch = gym.make_vec(ARM, num_envs=2, **kw)
    singles = [gym.make(ARM, **kw) for _ in range(2)]
    batch.reset(seed=3)
    for i, env in enumerate(singles):
        env.reset(seed=3 + i)
    assert type(singles[0].unwrapped._simulator).__name__ == "PinocchioArm"
    worst = 0.0
    for a in actions(batch, 100, scale=0.3):
        _, _, _, _, info = batch.step(a)
        for i, env in enumerate(singles):
            worst = max(worst, float(np.abs(info["state"][i] - env.step(a[i])[4]["state"]).max()))
    assert 0.0 < worst <= 1e-9, worst


@pytest.mark.parametrize("mode", ["same_step", "next_step"])
def test_autoreset_modes_and_terminations_match(mode):
    # a light pendulum at full torque leaves its state bounds: termination, then autoreset, in both modes
    kw = {"params": PendulumParams(m=0.05), "duration": 2.0, "reference": "step"}
    assert compare_with_sync("nmpc_gym/InvertedPendulum-v0", n_steps=200, mode=mode, **kw) > 0
    env = gym.make_vec("nmpc_gym/InvertedPendulum-v0", num_envs=2, autoreset_mode=mode, **kw)
    env.reset(seed=0)
    a = np.full((2, 1), 20.0)
    for _ in range(200):
        _, _, term, _, info = env.step(a)
        if term.any():
            break
    assert term.any(), "the light pendulum never diverged: the termination path went untested"
    if mode == "same_step":
        assert info["_final_obs"][term].all() and info["final_info"]["diverged"][term].all()


@pytest.mark.parametrize("reference", ["callable", "array"])
def test_fixed_references_match_the_single_env(reference):
    r = (lambda t: 0.3 * np.sin(3.0 * t)) if reference == "callable" else 0.2 * np.ones((40, 1))
    assert compare_with_sync("nmpc_gym/InvertedPendulum-v0", reference=r, duration=0.3) > 0


@pytest.mark.parametrize("env_id", IDS)
def test_env_i_is_the_single_env_seeded_seed_plus_i(env_id):
    """Directly against single envs (not through SyncVectorEnv): every value of the step and its info."""
    kw = compiled(env_id, reference="random", measurement_noise=0.01)
    batch = gym.make_vec(env_id, num_envs=4, **kw)
    singles = [gym.make(env_id, **kw) for _ in range(4)]
    obs, info = batch.reset(seed=5)
    for i, env in enumerate(singles):
        o, inf = env.reset(seed=5 + i)
        assert np.array_equal(obs[i], o) and info["reference_name"][i] == inf["reference_name"]
    for a in actions(batch, 60):
        obs, rew, term, trunc, info = batch.step(a)
        for i, env in enumerate(singles):
            o, r, te, tr, inf = env.step(a[i])
            assert np.array_equal(obs[i], o) and rew[i] == r and term[i] == te and trunc[i] == tr
            for key in ("state", "output", "reference", "time", "stage_cost", "saturated", "diverged"):
                assert np.array_equal(info[key][i], inf[key]), key
    # negative control: env 0 against the single env seeded with env 1's seed differs
    other = gym.make(env_id, **kw)
    assert not np.array_equal(batch.reset(seed=5)[0][0], other.reset(seed=6)[0])


def test_disabled_autoreset_and_reset_mask():
    kw = {"duration": 0.1}
    env = gym.make_vec("nmpc_gym/VanDerPol-v1", num_envs=3, autoreset_mode="disabled", **kw)
    ref = gym.make_vec(
        "nmpc_gym/VanDerPol-v1",
        num_envs=3,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED},
        **kw,
    )
    assert data_equivalence(env.reset(seed=1), ref.reset(seed=1), exact=True)
    a = np.zeros((3, 1))
    for _ in range(10):
        assert data_equivalence(env.step(a), ref.step(a), exact=True)
    with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
        env.step(a)
    mask = np.array([True, False, True])
    assert data_equivalence(
        env.reset(options={"reset_mask": mask}), ref.reset(options={"reset_mask": mask}), exact=True
    )


def test_arm_batch_against_pinocchio():
    """The batch steps the compiled closed form; the single env steps pin.aba: 1e-9 over 10 s, random inputs.

    Inputs up to 30 % of the limits swing the arm through |q|, |dq| up to 20 (measured max difference 2e-12).
    At 90 % of the limits the arm spins chaotically and the two implementations' round-off grows from 5e-14
    after 1 s to 2e-10 after 5 s and 4e-7 after 10 s: chaos amplifying 1e-16, not a model difference.
    """
    kw = {"duration": 10.0, "reference": "sine"}
    batch = gym.make_vec(ARM, num_envs=2, **kw)
    singles = [gym.make(ARM, **kw) for _ in range(2)]
    batch.reset(seed=3)
    for i, env in enumerate(singles):
        env.reset(seed=3 + i)
    assert type(singles[0].unwrapped._simulator).__name__ == "PinocchioArm"
    worst = 0.0
    for a in actions(batch, 1000, scale=0.3):
        _, _, _, _, info = batch.step(a)
        for i, env in enumerate(singles):
            worst = max(worst, float(np.abs(info["state"][i] - env.step(a[i])[4]["state"]).max()))
    assert worst <= 1e-9, worst
    assert worst > 0.0  # two implementations, not one (else this test would compare a thing with itself)


def test_a_plant_of_truth_without_compiled_counterpart_is_refused():
    def other_truth(params, dt, substeps):  # the truth is a stiffer spring than the compiled deriv
        return SPRING.make_model(dataclasses.replace(params, k=2.0 * params.k), dt, substeps)

    stiff = dataclasses.replace(SPRING, true_dynamics=other_truth)
    with pytest.raises(ValueError, match="no compiled counterpart"):
        TrackingVectorEnv(2, single=functools.partial(TrackingEnv, stiff))
    TrackingVectorEnv(2, single=functools.partial(TrackingEnv, stiff), dynamics="compiled")  # asked for: allowed
    with pytest.raises(ValueError, match="compiled dynamics only"):
        gym.make_vec(ARM, num_envs=2, dynamics="truth")


def test_vector_api():
    env = gym.make_vec("nmpc_gym/TwoLinkArm-v0", num_envs=5, preview=10)
    single = gym.make("nmpc_gym/TwoLinkArm-v0", preview=10)
    assert isinstance(env.unwrapped, TrackingVectorEnv)  # the default way to batch
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.single_observation_space == single.observation_space
    assert env.observation_space == gym.vector.utils.batch_space(single.observation_space, 5)
    assert env.action_space == gym.vector.utils.batch_space(single.action_space, 5)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(info) >= {"state", "_state", "params", "_params", "reference_name"}
    obs2, *_ = env.step(env.action_space.sample())
    obs_copy = obs2.copy()
    env.step(env.action_space.sample())
    env.reset(seed=1, options={"reset_mask": np.array([True] * 5)})
    assert np.array_equal(obs2, obs_copy), "a later step or reset wrote into an array a step returned"
    assert benchmark_vector_step(env, target_duration=0.05, seed=0) > 0
    frames = gym.make_vec("nmpc_gym/TwoLinkArm-v0", num_envs=2, render_mode="rgb_array")
    frames.reset(seed=0)
    assert len(frames.render()) == 2 and frames.render()[0].ndim == 3
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(np.zeros((5, 2)))


def test_seeds_as_list_and_none():
    env = gym.make_vec("nmpc_gym/VanDerPol-v1", num_envs=3, reference="random")
    a = env.reset(seed=[4, 5, 6])[0]
    b = env.reset(seed=4)[0]
    assert np.array_equal(a, b)
    c = env.reset(seed=[None, 5, None])[0]
    assert np.array_equal(c[1], b[1])
    env.reset()  # fresh entropy: runs


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"num_envs": 0}, "num_envs"),
        ({"autoreset_mode": "sometimes"}, "autoreset_mode must be"),
        ({"render_mode": "human"}, "render_mode of a batch"),
        ({"reference": "squiggle"}, "unknown reference"),  # the single env's own validation
        ({"preview": -1}, "preview"),
    ],
)
def test_bad_construction(bad, match):
    kw = {"num_envs": 2, **bad}
    with pytest.raises(ValueError, match=match):
        gym.make_vec("nmpc_gym/InvertedPendulum-v0", num_envs=kw.pop("num_envs"), **kw)


def test_bad_steps_and_seeds():
    env = gym.make_vec("nmpc_gym/TwoLinkArm-v0", num_envs=3)
    with pytest.raises(gym.error.ResetNeeded, match="never reset"):
        env.step(np.zeros((3, 2)))
    for seed, match in ((-1, "seed must be"), ([1, 2], "one per env"), ([0, -3, 1], r"seed\[1\]"), ("7", "seed")):
        with pytest.raises(ValueError, match=match):
            env.reset(seed=seed)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        env.step(np.zeros((3, 1)))
    bad = np.zeros((3, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="env 2"):
        env.step(bad)
    with pytest.raises(ValueError, match="real numbers"):
        env.step(np.zeros((3, 2), dtype=complex))
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(3, dtype=bool)})


def test_gymnasium_vector_wrappers():
    """Gymnasium's own vector wrappers run on the batch and give what they give on SyncVectorEnv."""
    from gymnasium.wrappers.vector import DictInfoToList, NormalizeObservation, RecordEpisodeStatistics

    kw = {"duration": 0.2, "reference": "step"}
    outs = []
    for mode in ("vector_entry_point", "sync"):
        env = gym.make_vec("nmpc_gym/VanDerPol-v1", num_envs=3, vectorization_mode=mode, **kw)
        env = DictInfoToList(RecordEpisodeStatistics(NormalizeObservation(env)))
        out = [env.reset(seed=2)]
        out += [env.step(a) for a in actions(env, 45)]
        for *_, infos in out[1:]:
            for info in infos:
                info.get("episode", {}).pop("t", None)  # the episode's wall time
        outs.append(out)
    assert data_equivalence(outs[0], outs[1], exact=True)
    assert any("episode" in info for *_, infos in outs[0][1:] for info in infos)  # episodes ended and were counted


def test_reset_options_reach_every_env():
    x0 = np.array([0.1, -0.2])
    batch = gym.make_vec("nmpc_gym/InvertedPendulum-v0", num_envs=3)
    single = gym.make("nmpc_gym/InvertedPendulum-v0")
    obs, _ = batch.reset(seed=0, options={"initial_state": x0})
    assert np.array_equal(obs[2], single.reset(seed=2, options={"initial_state": x0})[0])
    assert np.array_equal(obs[:, :2], np.tile(x0, (3, 1)))
    with pytest.raises(ValueError, match="unknown reset options"):
        batch.reset(options={"initial_stat": x0})


RESET_CASES = {
    "step": {"reference": "step"},
    "sine": {"reference": "sine"},
    "irregular": {"reference": "irregular"},
    "random": {"reference": "random"},
    "fixed": {"reference": "chirp"},
    "mixture": {"reference": {"step": 1.0, "sine": 0.5, "irregular": 1.0, "random": 2.0, "step_fixed": 0.3}},
    "randomize_noise": {"reference": "random", "randomize": "mismatch", "measurement_noise": 0.02},
}


def reset_pair(env_id, num_envs, **kw):
    """The compiled resets and the per-env Python path they replaced (PerEnvResetVectorEnv), same task."""
    from nmpc_gym.envs.vector import PerEnvResetVectorEnv

    spec = gym.spec(env_id)  # its entry point: the env class's path, or the partial of an own plant
    single = spec.entry_point if callable(spec.entry_point) else type(gym.make(env_id).unwrapped)
    kw = {**spec.kwargs, **kw}
    if kw.get("randomize") == "mismatch":
        kw["randomize"] = {gym.make(env_id).unwrapped.plant.mismatch_field: (0.7, 1.3)}
    return TrackingVectorEnv(num_envs, single=single, **kw), PerEnvResetVectorEnv(num_envs, single=single, **kw)


def same_generators(new, old):
    from nmpc_gym import streams

    return all(
        (a is None and b is None) or np.array_equal(streams.state_of(a), streams.state_of(b))
        for a, b in zip(new.np_randoms, old.np_randoms, strict=True)
    )


@pytest.mark.parametrize("case", list(RESET_CASES))
@pytest.mark.parametrize("env_id", IDS)
def test_compiled_resets_equal_the_per_env_python_path(env_id, case):
    """Seeded resets (several seeds, a list with None, a mask), unseeded ones and autoresets (0.3 s episodes):
    observations, infos, steps and every env's generator equal the old per-env draws bit for bit."""
    new, old = reset_pair(env_id, 5, duration=0.3, **RESET_CASES[case])
    for seed in (0, 7, 2**40 + 3, [3, None, 2**70, 0, None]):
        assert data_equivalence(new.reset(seed=seed), old.reset(seed=seed), exact=True), seed
        assert same_generators(new, old)
    mask = np.array([True, False, True, False, False])
    assert data_equivalence(
        new.reset(options={"reset_mask": mask}), old.reset(options={"reset_mask": mask}), exact=True
    )
    for t, a in enumerate(actions(new, 70)):  # about two autoresets per env
        assert data_equivalence(new.step(a), old.step(a), exact=True), f"step {t}"
    assert same_generators(new, old)
    assert data_equivalence(new.reset(), old.reset(), exact=True)  # no seed: the generators continue


def test_compiled_resets_of_paths_and_initial_states():
    new, old = reset_pair(ARM, 3, reference={"circle": 1.0, "figure8": 1.0, "sine": 1.0})
    x0 = np.array([0.1, -0.2, 0.0, 0.3])
    for options in (None, {"initial_state": x0}):
        assert data_equivalence(new.reset(seed=4, options=options), old.reset(seed=4, options=options), exact=True)
    assert set(new.reset(seed=4)[1]["reference_name"]) > {"circle"}  # a path was drawn (seeds 4-6)
    with pytest.raises(ValueError, match="outside the state limits"):
        new.reset(options={"initial_state": np.full(4, 1e6)})


def test_resets_do_not_compile():
    """The batch compiles (or loads) its reset kernels at construction: a reset of any kind adds no signature."""
    from nmpc_gym import references
    from nmpc_gym.envs import step, vector

    mixture = {"random": 1.0, "sine": 1.0, "irregular": 1.0}
    env = gym.make_vec(ARM, num_envs=3, reference=mixture, measurement_noise=0.01)
    kernels = (vector._reset_kernel, step.draw_rows, references._sine_arguments, references._scale)
    kernels += (references._irregular_arguments, references._irregular_sum, references._sign_of_sin_where_certain)
    before = [len(k.signatures) for k in kernels]
    names = set()
    for seed in (0, [1, None, 2**70], 5, 8):
        names |= set(
            env.reset(seed=seed, options={"initial_state": np.zeros(4)} if seed == 5 else None)[1]["reference_name"]
        )
    assert names == set(mixture)  # every family was drawn
    for a in actions(env, 40):
        env.step(a)
    assert [len(k.signatures) for k in kernels] == before

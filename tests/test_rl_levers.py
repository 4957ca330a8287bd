"""The RL levers: incremental actions, the residual on PID, observation normalisation, the annealed
tolerance reward, domain randomisation of the mismatch field; each checked against an independent computation
(the PID agent, SB3's VecNormalize, the formula) and with the acting adapter equal to the training env."""

import gymnasium as gym
import numpy as np
import pytest

import agents
import nmpc_gym
from dataclasses import replace

from agents.rl.config import SHIPPED
from agents.rl.features import Features, ObsNormalization
from agents.rl.policy import RLAgent, sb3
from agents.rl.residual import Residual
from agents.rl.reward import TOLERANCE_BONUS, TRAIN_COST_CLIP, TrainingReward
from agents.rl.training import make_training_env, randomize_plant, train, training_mixture
from agents.rl.vec_env import make_rl_vec_env
from nmpc_gym.evaluation.episode import rollout

PEND, VDP, ARM = nmpc_gym.ENV_IDS


def test_incremental_actions_accumulate_clip_and_reset():
    task = gym.make(PEND).unwrapped.task
    inc = Features.for_task(task, increment=0.25).tracker(task, 2)
    plain = Features.for_task(task).tracker(task, 2)
    out = np.array([[1.0], [-3.0]])  # the second output is clipped to -1 before it is scaled
    steps = [inc.batch_action(out).copy() for _ in range(5)]
    assert np.allclose([s[:, 0] for s in steps], [[0.25, -0.25], [0.5, -0.5], [0.75, -0.75], [1.0, -1.0], [1.0, -1.0]])
    assert np.array_equal(inc.last_action, steps[-1])
    inc.reset(np.array([0]))
    assert np.allclose(inc.batch_action(np.array([[0.4], [0.0]]))[:, 0], [0.1, -1.0])  # stream 0 restarted
    # negative control: without increment the action is the (clipped) output, whatever came before
    for _ in range(3):
        assert np.array_equal(plain.batch_action(out), np.array([[1.0], [-1.0]]))


def test_increment_needs_the_previous_action_and_a_sane_size():
    task = gym.make(PEND).unwrapped.task
    with pytest.raises(ValueError, match="needs previous_action=True"):
        Features.for_task(task, previous_action=False, increment=0.1)
    for bad in (0.0, -0.1, 2.5, float("nan")):
        with pytest.raises(ValueError, match="increment"):
            Features.for_task(task, increment=bad)


def test_residual_with_a_zero_policy_is_the_pid_agent():
    """The residual's base is PID: a policy that outputs 0 must give PID's episode exactly; a constant output
    shifts every input by scale x limit (within the limits)."""
    for env_id in (PEND, ARM):
        env = gym.make(env_id, reference="sine")
        task = env.unwrapped.task
        pid = agents.make("pid", env)
        ref = rollout(env, pid, seed=3)
        streams = Residual(scale=0.3).streams(task)
        obs, _ = env.reset(seed=3)
        us = []
        for _ in range(len(ref.actions)):
            x, r = task.split(obs)
            us.append(streams.inputs(x[None], r[:1], np.zeros((1, task.nu)))[0])
            obs, *_ = env.step(us[-1])
        assert np.array_equal(np.array(us), ref.actions)
        streams.reset()
        x, r = task.split(env.reset(seed=3)[0])
        base = streams.inputs(x[None], r[:1], np.zeros((1, task.nu)))[0]
        streams.reset()
        shifted = streams.inputs(x[None], r[:1], np.full((1, task.nu), 0.5))[0]
        assert np.allclose(shifted, np.clip(base + 0.15 * task.u_max, -task.u_max, task.u_max))


def test_residual_streams_advance_every_pid_in_one_call_as_separate_pids_do():
    """n streams in one compiled call equal n separate PID objects bit for bit, with partial rows and resets."""
    from agents.pid import PID, PIDGains

    for env_id in (PEND, ARM):
        task = gym.make(env_id).unwrapped.task
        n, rng = 6, np.random.default_rng(0)
        streams, pids = Residual(scale=0.3).streams(task, n), [PID(task, PIDGains()) for _ in range(n)]
        x0, y0 = np.array(task.plant.nominal_state), np.array(task.plant.nominal_state)[task.output_index]
        for step in range(40):
            rows = np.sort(rng.choice(n, size=rng.integers(1, n + 1), replace=False))
            X = x0 + 0.3 * rng.standard_normal((len(rows), x0.size))
            R = y0 + 0.3 * rng.standard_normal((len(rows), y0.size))
            A = rng.uniform(-1, 1, (len(rows), task.nu))
            u = streams.inputs(X, R, A, rows)
            base = np.stack([pids[i](X[k], R[k]) for k, i in enumerate(rows)])
            assert np.array_equal(u, np.clip(base + 0.3 * A * task.u_max, -task.u_max, task.u_max)), step
            if step % 7 == 3:  # new episodes on some streams
                done = rows[::2]
                streams.reset(done)
                for i in done:
                    pids[i].reset()
        assert np.array_equal(streams.integrals, np.stack([p.integral for p in pids]))
        assert np.any(streams.integrals != 0)  # the integrals moved, so the check above means something


def test_residual_spec_refuses_bad_values():
    with pytest.raises(ValueError, match="unknown residual base 'mpc'; valid: \\['pid'\\]"):
        Residual("mpc")
    for bad in (0.0, -1.0, 3.0):
        with pytest.raises(ValueError, match="scale"):
            Residual(scale=bad)


def test_obs_normalization_equals_vec_normalize():
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(
        make_rl_vec_env(ARM, 4, reward=TrainingReward("rate", cost_clip=TRAIN_COST_CLIP)),
        norm_reward=False,
        clip_obs=10.0,
    )
    venv.seed(0)
    obs = venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, *_ = venv.step(rng.uniform(-1, 1, (4, 2)).astype(np.float32))
    raw = venv.get_original_obs()
    frozen = ObsNormalization.of(venv)
    assert np.array_equal(frozen(raw), venv.normalize_obs(raw)) and frozen(raw).dtype == np.float32
    assert ObsNormalization.from_json(__import__("dataclasses").asdict(frozen)) == frozen
    assert not np.allclose(frozen(raw), raw)  # the statistics moved: the check is not trivial


@pytest.mark.parametrize("lever", ["residual", "increment", "normalize"])
def test_acting_adapter_equals_the_training_env(lever):
    """A live policy acting through RLAgent in a single env gives the same stage costs as the same policy
    stepping the native training batch (n = 1, the env's own reward), step by step: training and acting
    apply the residual, the increment and the normalisation identically."""
    lib, torch = sb3()
    torch.set_num_threads(1)
    task = gym.make(PEND).unwrapped.task
    features = Features.for_task(task, increment=0.3 if lever == "increment" else None)
    residual = Residual() if lever == "residual" else None
    venv = make_rl_vec_env(PEND, 1, features, TrainingReward(), residual, reference="sine", duration=3.0)
    model = lib.PPO("MlpPolicy", venv, seed=1, device="cpu", policy_kwargs={"log_std_init": 0.5})
    norm = None
    if lever == "normalize":
        norm = ObsNormalization((0.1,) * features.dim(task), (4.0,) * features.dim(task), 10.0, 1e-8)
    venv.seed(5)
    f = venv.reset()
    costs = []
    for _ in range(300):  # the whole 3 s episode
        g = norm(f) if norm is not None else f
        with torch.no_grad():
            out = model.policy._predict(torch.as_tensor(g), deterministic=True).numpy()
        f, reward, done, _ = venv.step(out)
        costs.append(-float(reward[0]))
    agent = RLAgent.from_model(task, "ppo", model, features, residual, norm)
    ep = rollout(gym.make(PEND, reference="sine", duration=3.0), agent, seed=5)
    assert done[0] and len(ep.rewards) == 300
    assert np.allclose(-ep.rewards, costs, rtol=1e-6, atol=1e-9)  # float32 rewards
    # negative control: the adapter without the lever acts differently
    other = RLAgent.from_model(task, "ppo", model, Features.for_task(task), None, None)
    assert not np.allclose(-rollout(gym.make(PEND, reference="sine", duration=3.0), other, seed=5).rewards, costs)


def test_tolerance_bonus_is_the_formula_annealed_by_the_env():
    """The bonus on the error after each step, episode ends included (there, on the episode's last observation,
    not on the next episode's first), its width annealed by the env's own step count (streams x steps, SB3's
    num_timesteps before the step): computed here from the raw batch's own step output."""
    scale = gym.make(VDP).unwrapped.task.plant.rl_error_scale
    plain = TrainingReward("rate", cost_clip=TRAIN_COST_CLIP)
    annealed = replace(plain, tolerance=(1.0, 0.05), anneal_steps=60, error_scale=scale)
    kw = {"reference": "sine", "duration": 0.2}
    env, tol = make_rl_vec_env(VDP, 3, reward=plain, **kw), make_rl_vec_env(VDP, 3, reward=annealed, **kw)
    inner = tol.venv
    raw_step, seen = inner.venv.step, {}

    def step(u):
        seen["out"] = raw_step(u)
        return seen["out"]

    inner.venv.step = step
    for v in (env, tol):
        v.seed(2)
        v.reset()
    task = inner.task
    rng = np.random.default_rng(0)
    n_done, largest = 0, 0.0
    for k in range(45):  # two episode ends per env; 135 env steps, beyond the 60 of the annealing
        a = rng.uniform(-1, 1, (3, task.nu)).astype(np.float32)
        _, r0, *_ = env.step(a)
        _, r1, done, _ = tol.step(a)
        obs, _, term, trunc, infos = seen["out"]
        last = obs.copy()
        for i in np.flatnonzero(term | trunc):
            last[i] = infos["final_obs"][i]
        n_done += int(done.sum())
        e = last[:, task.reference_slice][:, : task.ny] - last[:, task.state_slice][:, task.output_index]
        width = 1.0 * 0.05 ** min(3 * k / 60, 1.0)
        bonus = TOLERANCE_BONUS * np.exp(-np.sum((e / (width * scale)) ** 2, axis=1))
        assert np.allclose(r1 - r0, bonus, atol=1e-6)
        largest = max(largest, float(bonus.max()))
    assert n_done == 6 and inner.num_timesteps == 135
    assert largest > 0.1  # the bonus is not negligible: the comparison above is not trivially met


def test_tolerance_width_is_annealed_geometrically():
    reward = TrainingReward(tolerance=(1.0, 0.01), anneal_steps=1000, error_scale=0.5)
    for t, want in ((0, 1.0), (500, 0.1), (1000, 0.01), (2000, 0.01)):
        assert reward.width(t) == pytest.approx(want)
    assert TrainingReward().width(10) is None
    with pytest.raises(ValueError, match="anneal_steps"):
        TrainingReward(tolerance=(1.0, 0.01), error_scale=0.5)
    with pytest.raises(ValueError, match="runs on the native batch"):
        make_training_env(PEND, reward=reward)


def test_randomize_plant_is_the_plant_field():
    assert randomize_plant(PEND) == {"m": (0.7, 1.3)}
    assert randomize_plant(ARM, 0.2) == {"m2": (0.8, 1.2)}
    for bad in (0.0, 1.0, -0.3):
        with pytest.raises(ValueError, match="fraction"):
            randomize_plant(VDP, bad)


def test_train_config_refuses_bad_levers():
    cases = [
        ({"tolerance": (1.0, 0.1), "vec_env": "dummy"}, "runs on the native batch"),
        ({"tolerance": (1.0,)}, "tolerance must be"),
        ({"utd": 0.5}, "utd .* not ppo"),
        ({"lr_schedule": "cosine"}, "unknown lr_schedule 'cosine'; valid: \\['constant', 'linear'\\]"),
        ({"rate_weight": 0.0}, "rate_weight"),
        ({"residual": "pid"}, "residual must be an agents.rl.residual.Residual"),
        ({"reward": "size"}, "unknown training reward 'size'"),
        ({"steps": 0}, "steps must be an integer >= 1"),
        ({"n_envs": 2.5}, "n_envs must be an integer"),
        ({"hyperparameters": {"n_step": 64}}, "unknown hyperparameter\\(s\\) \\['n_step'\\] for ppo"),
        ({"randomize": {"m": (0.7,)}}, "randomize\\['m'\\] must be \\(low, high\\)"),
        ({"algo": "a2c"}, "algo"),
    ]
    for fields, match in cases:
        with pytest.raises(ValueError, match=match):
            replace(SHIPPED["ppo"], **fields)


def test_missing_residual_model_says_how_to_train_it(tmp_path):
    with pytest.raises(ValueError, match="--algo ppo --residual pid"):
        agents.make("ppo_residual", gym.make(VDP), model_path=tmp_path / "none.zip")
    with pytest.raises(ValueError, match="--algo ppo --disturbance 0.15 --history 4"):
        agents.make("ppo_dr", gym.make(VDP), model_path=tmp_path / "none.zip")


def test_levers_keep_native_equal_to_dummy():
    """Residual and increment change both training paths the same way (bit for bit)."""
    from stable_baselines3.common.env_util import make_vec_env

    features = Features.for_task(gym.make(ARM).unwrapped.task, increment=0.2)
    kw = {"duration": 0.5, "dynamics": "compiled"}
    r = TrainingReward("rate", cost_clip=TRAIN_COST_CLIP)
    dummy = make_vec_env(
        lambda: make_training_env(ARM, features=features, reward=r, residual=Residual(), **kw), n_envs=3, seed=4
    )
    native = make_rl_vec_env(ARM, 3, features, r, Residual(), reference=training_mixture(ARM), **kw)
    native.seed(4)
    assert np.array_equal(dummy.reset(), native.reset())
    rng = np.random.default_rng(0)
    for _ in range(110):
        a = rng.uniform(-1.5, 1.5, (3, 2)).astype(np.float32)
        (o1, r1, d1, _), (o2, r2, d2, _) = dummy.step(a), native.step(a)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)


def test_linear_schedule_and_utd_reach_sb3(tmp_path):
    """The linear schedule is the function SB3 trains with (saved in the model), utd sets gradient_steps."""
    from stable_baselines3 import PPO

    ppo = SHIPPED["ppo"]
    hp = {**ppo.hyperparameters, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
    config = replace(ppo, steps=256, n_envs=4, eval_freq=10**6, hyperparameters=hp, lr_schedule="linear")
    meta = train(PEND, config, out=tmp_path)
    model = PPO.load(meta["model_path"], device="cpu")
    lr0 = meta["hyperparameters"]["learning_rate"]
    assert model.lr_schedule(1.0) == pytest.approx(lr0) and model.lr_schedule(0.25) == pytest.approx(0.25 * lr0)
    sac = train(PEND, replace(SHIPPED["sac"], steps=64, n_envs=8, utd=0.5, eval_freq=10**6), out=tmp_path)
    assert sac["hyperparameters"]["gradient_steps"] == 4 and sac["utd"] == 0.5
    assert sac["config"]["hyperparameters"]["gradient_steps"] == 1  # the config keeps the table; utd replaces it


@pytest.mark.slow
def test_tiny_residual_and_normalized_training_writes_loadable_models(tmp_path):
    ppo = SHIPPED["ppo"]
    config = replace(
        ppo,
        steps=4096,
        n_envs=16,
        eval_freq=2048,
        residual=Residual(),
        normalize=True,
        increment=0.2,
        tolerance=(1.0, 0.2),
        hyperparameters={**ppo.hyperparameters, "n_steps": 128, "batch_size": 512},
    )
    meta = train(PEND, config, out=tmp_path)
    assert meta["agent"] == "ppo_residual" and meta["residual"] == {"base": "pid", "scale": 0.3}
    # the legacy mapping (metadata without "config") recovers every lever of this config too
    from agents.rl.config import TrainConfig, legacy_config

    assert TrainConfig.from_metadata(meta) == config
    assert legacy_config({k: v for k, v in meta.items() if k != "config"}) == config
    assert meta["obs_normalization"] is not None and meta["features"]["increment"] == 0.2
    assert len(meta["validation_wall_s"]) == len(meta["validation_score"]) >= 2
    agent = agents.make("ppo_residual", gym.make(PEND), model_path=meta["model_path"])
    assert agent.residual is not None and agent.normalization is not None
    ep = rollout(gym.make(PEND, reference="sine", duration=0.5), agent, seed=0)
    assert np.isfinite(ep.actions).all()

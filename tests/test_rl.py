import copy
import json
import pickle

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import agents  # noqa: E402
import nmpc_gym  # noqa: E402
from dataclasses import replace  # noqa: E402

from agents.rl import SHIPPED, Features, RLEnvWrapper, TrainingReward, default_model_path, train  # noqa: E402
from agents.rl import training_mixture  # noqa: E402
from nmpc_gym.evaluation import Agent  # noqa: E402

IDS = list(nmpc_gym.ENV_IDS)
# sac is no default agent: its models are those of the v0 envs (the earlier baseline)
SAC_IDS = [i.replace("VanDerPol-v1", "VanDerPol-v0") for i in IDS]


def test_features_of_a_hand_made_observation():
    env = gym.make(IDS[2], preview=40)
    task = env.unwrapped.task
    f = Features.for_task(task)
    assert f.preview_steps == (0, 1, 2, 4, 8, 16, 32) and f.integral_time == 1.0 and f.previous_action
    tracker = f.tracker(task)
    x = np.array([-1.0, 0.5, 10.0, -100.0])
    R = np.tile([-0.5, 0.5], (41, 1))
    R[32] = [-1.0, 1.5]
    out = tracker.features(x, R)
    np.testing.assert_allclose(out[:4], [-1.0, 0.5, 2.0, -10.0])  # velocity -20 clipped to -10
    np.testing.assert_allclose(out[4:6], [1.0, 0.0])  # (r - y) / 0.5 at j = 0
    np.testing.assert_allclose(out[16:18], [0.0, 2.0])  # j = 32
    np.testing.assert_allclose(out[18:20], [0.01 * 0.5 / 0.5, 0.0])  # integral: e dt / (scale tau)
    np.testing.assert_allclose(out[20:], [0.0, 0.0])  # no previous action yet
    assert out.dtype == np.float32 and out.shape == (f.dim(task),) == (22,)


def test_integral_feature_integrates_clamps_and_resets():
    env = gym.make(IDS[1])
    task = env.unwrapped.task
    tracker = Features.for_task(task).tracker(task)
    x, R = np.zeros(2), np.full((task.preview + 1, 1), 0.25)  # constant error 0.25
    for _ in range(100):  # 1 s
        f = tracker.features(x, R)
    assert f[-2] == pytest.approx(0.25 / 0.5, rel=1e-6)  # integral of e over 1 s / (error_scale tau)
    for _ in range(1000):
        f = tracker.features(x, R)
    assert f[-2] == pytest.approx(3.0)  # anti-windup clamp
    tracker.action(np.array([0.7]))
    assert tracker.features(x, R)[-1] == pytest.approx(0.7)
    tracker.reset()
    f = tracker.features(x, R)
    assert f[-2] == pytest.approx(0.005) and f[-1] == 0.0
    off = Features.for_task(task, integral_time=None, previous_action=False)
    assert off.dim(task) == 2 + 7  # negative control: the plain features have neither
    with pytest.raises(ValueError, match="integral_time must be"):
        Features((1.0, 1.0), 0.5, (0, 1), integral_time=-1.0)
    with pytest.raises(ValueError, match="state_scale must be > 0"):
        Features((1.0, 0.0), 0.5, (0, 1))


@pytest.mark.parametrize("env_id", SAC_IDS)
def test_the_adapter_resets_its_features_with_the_episode(env_id):
    """Same seed, same actions bit for bit, whatever ran before (the integral does not leak)."""
    from nmpc_gym.evaluation.episode import rollout

    env = gym.make(env_id, reference="step", duration=1.0)
    agent = agents.make("sac", env)
    assert agent.features.integral_time and agent.features.previous_action  # the shipped models are stateful
    first = rollout(env, agent, seed=3).actions
    rollout(env, agent, seed=4)
    np.testing.assert_array_equal(first, rollout(env, agent, seed=3).actions)


def test_training_mixture_covers_every_named_family():
    mix = training_mixture(IDS[2])
    assert set(mix) == {"step", "sine", "irregular", "random", "circle", "figure8"}
    assert set(training_mixture(IDS[0])) == {"step", "sine", "irregular", "random"}


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")  # checking the wrapper is the point
def test_training_wrapper_passes_the_checker():
    from gymnasium.utils.env_checker import check_env

    env = RLEnvWrapper(gym.make(IDS[0]), Features.for_task(gym.make(IDS[0]).unwrapped.task))
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (2 + 7 + 1 + 1,)  # state, errors, integral, last action
    assert env.action_space.high.tolist() == [1.0]


def test_missing_model_says_how_to_train_it(tmp_path):
    with pytest.raises(ValueError, match=r"python scripts/train_rl.py --env nmpc_gym/VanDerPol-v1 --algo td3"):
        agents.make("td3", gym.make(IDS[1]), model_path=tmp_path / "none.zip")


def test_rl_agents_reject_model_params_and_unknown_options():
    env = gym.make(IDS[0])
    with pytest.raises(ValueError, match="no prediction model"):
        agents.make("sac", env, model_params=env.unwrapped.params)
    with pytest.raises(ValueError, match="valid options: \\['model_path'\\]"):
        agents.make("sac", env, horizon=3)


@pytest.mark.parametrize("env_id", SAC_IDS)
def test_pretrained_sac_loads_and_acts(env_id):
    assert default_model_path("sac", env_id).is_file(), "the package ships a SAC model per v0 env"
    env = gym.make(env_id, reference="irregular_fixed")
    agent = agents.make("sac", env)
    assert isinstance(agent, Agent)
    obs, _ = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(20):
        u = agent.act(obs)
        assert u.shape == env.action_space.shape and np.all(np.abs(u) <= env.unwrapped.task.u_max)
        assert agent.last_info["compute_time"] > 0 and agent.last_info["fallback"] is None
        obs, *_ = env.step(u)
    u2, _ = agent.predict(obs[None], None, np.array([False]))
    assert u2.shape == (1,) + env.action_space.shape
    meta = agent.metadata
    assert meta["env_id"] == env_id and meta["steps"] > 0 and meta["train_wall_s"] > 0


def test_model_trained_for_another_env_is_refused():
    with pytest.raises(ValueError, match=r"trained as sac \(sac\) on nmpc_gym/TwoLinkArm-v0"):
        agents.make("sac", gym.make(IDS[0]), model_path=default_model_path("sac", IDS[2]))


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_tiny_training_run_writes_a_loadable_model(tmp_path, algo):
    # PPO: 8 envs x 128 steps (the shipped 128 envs roll out 16k steps at least)
    tiny = {"steps": 300, "eval_freq": 150, "checkpoint_freq": 150} if algo != "ppo" else {"steps": 1024, "n_envs": 8}
    meta = train(IDS[1], replace(SHIPPED[algo], **{"eval_freq": 150, "checkpoint_freq": 150, **tiny}), out=tmp_path)
    assert meta["steps"] >= 300 and (tmp_path / f"{algo}_VanDerPol-v1.json").is_file()
    stored = json.loads((tmp_path / f"{algo}_VanDerPol-v1.json").read_text())
    from agents.rl import HYPERPARAMS

    assert stored["hyperparameters"]["learning_rate"] == HYPERPARAMS[algo]["learning_rate"]
    assert stored["validation_timesteps"] and stored["dt"] == 0.01
    assert stored["chosen_score"] == min(stored["validation_score"]) and stored["training_references"]
    agent = agents.make(algo, gym.make(IDS[1]), model_path=meta["model_path"])
    obs, _ = gym.make(IDS[1]).reset(seed=0)
    assert np.all(np.isfinite(agent.act(obs)))
    assert any((tmp_path / f"{algo}_VanDerPol-v1_ckpt").iterdir())
    for clone_of in (lambda a: pickle.loads(pickle.dumps(a)), copy.deepcopy):  # every RL agent pickles
        clone = clone_of(agent)
        for _ in range(3):
            np.testing.assert_array_equal(clone.act(obs), agent.act(obs))


# the shipped PPO's mean nRMSE on sine seeds 0-4, measured at 0.0036, 0.043, 0.010: the bound is 1.5x that
PPO_SINE_BOUND = {IDS[0]: 0.0055, IDS[1]: 0.065, IDS[2]: 0.015}


@pytest.mark.parametrize("env_id", IDS)
def test_pretrained_rl_agents_beat_pid_on_their_training_distribution(env_id):
    """Random family, seeds 0-4 (measured nRMSE pid / ppo / ppo_residual on the v0 models: pendulum 0.73 / 0.15 /
    0.45, Van der Pol 0.72 / 0.34 / 0.64, arm 0.55 / 0.18 / 0.34); and PPO on the sine family."""
    from nmpc_gym.evaluation.episode import rollout
    from nmpc_gym.evaluation.metrics import episode_metrics

    def score(name, ref):
        env = gym.make(env_id, reference=ref)
        agent = agents.make(name, env)
        return np.mean([episode_metrics(rollout(env, agent, seed), step=False)["nrmse_worst"] for seed in range(5)])

    s = {name: score(name, "random") for name in ("pid", "ppo", "ppo_residual")}
    assert s["ppo_residual"] < s["pid"], s  # the residual beats its own base
    assert s["ppo"] < 0.6 * s["pid"], s
    assert score("ppo", "sine") < PPO_SINE_BOUND[env_id]


def test_train_command_line_bad_input(tmp_path, capsys):
    from experiments.cli import train_main

    assert train_main(["--env", "nmpc_gym/Nope-v0", "--out", str(tmp_path)]) == 2
    assert "valid" in capsys.readouterr().err
    assert train_main(["--env", IDS[0], "--algo", "a2c", "--out", str(tmp_path)]) == 2
    assert "['sac', 'td3', 'ppo']" in capsys.readouterr().err
    assert train_main(["--env", IDS[0], "--steps", "0", "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_training_several_seeds_writes_one_model_each(tmp_path):
    from experiments.cli import train_main

    argv = [
        "--env",
        IDS[1],
        "--algo",
        "sac",  # PPO (the default) rolls out 128 envs x 128 steps at least
        "--steps",
        "400",
        "--eval-freq",
        "200",
        "--seeds",
        "0",
        "1",
        "--workers",
        "2",
        "--out",
        str(tmp_path),
        "--no-progress",
    ]
    assert train_main(argv) == 0
    for seed in (0, 1):
        meta = json.loads((tmp_path / f"sac_VanDerPol-v1_seed{seed}.json").read_text())
        assert meta["seed"] == seed and meta["steps"] >= 400 and meta["name"] == f"sac_VanDerPol-v1_seed{seed}"


def test_train_command_line_refuses_an_unknown_executor(tmp_path, capsys):
    from experiments.cli import train_main

    assert train_main(["--env", IDS[0], "--executor", "dask", "--out", str(tmp_path)]) == 2
    assert "valid: ['local', 'ray']" in capsys.readouterr().err


def test_the_training_wrapper_and_the_adapter_see_the_same_features():
    """Step by step, with the policy's actions: what SAC trains on is what it acts on."""
    from agents.rl import make_training_env

    env_id = IDS[2]
    agent = agents.make("sac", gym.make(env_id))
    seen = []
    compute = agent.tracker.features
    agent.tracker.features = lambda x, r: seen.append(compute(x, r)) or seen[-1]  # record what the policy sees
    wrapped = make_training_env(env_id, reference="sine", features=agent.features, reward=TrainingReward())
    plain = gym.make(env_id, reference="sine")
    f_wrapped, _ = wrapped.reset(seed=5)
    obs, _ = plain.reset(seed=5)
    agent.reset(seed=5)
    for _ in range(40):
        u = agent.act(obs)
        np.testing.assert_array_equal(f_wrapped, seen[-1])
        f_wrapped, *_ = wrapped.step(u / plain.unwrapped.task.u_max)
        obs, *_ = plain.step(u)
    assert len(seen) == 40 and np.any(seen[-1][-4:] != 0)  # the integral and the last action are in use


def test_a_policy_is_refused_at_another_period():
    with pytest.raises(ValueError, match=r"trained at dt = 0.01 s; this env runs at dt = 0.005 s"):
        agents.make("ppo", gym.make(IDS[1], dt=0.005, preview=200))


def test_rate_reward_penalises_input_changes_not_the_input():
    from agents.rl import make_training_env
    from agents.rl.reward import RATE_WEIGHT

    env = make_training_env(IDS[2], reference="step_fixed", reward=TrainingReward("rate"))
    plain = make_training_env(IDS[2], reference="step_fixed", reward=TrainingReward())
    env.reset(seed=0)
    plain.reset(seed=0)
    w = env.task.input_weights
    a = np.array([0.5, -0.25])
    _, r1, *_, info = env.step(a)
    _, r_env, *_ = plain.step(a)
    u = a * env.task.u_max
    tracking = info["stage_cost"] - np.sum(w * u**2)
    assert r_env == pytest.approx(-info["stage_cost"])
    assert r1 == pytest.approx(-(tracking + RATE_WEIGHT * np.sum(w * u**2)))  # from u_prev = 0
    _, r2, *_, info2 = env.step(a)  # the same input again: no rate penalty, no size penalty
    assert r2 == pytest.approx(-(info2["stage_cost"] - np.sum(w * u**2)))
    with pytest.raises(ValueError, match=r"unknown training reward 'size'; valid: \['env', 'rate'\]"):
        TrainingReward("size")

"""SB3 on the native batch (agents.rl.vec_env): the same observations, rewards, dones and terminal observations
as SB3's DummyVecEnv over RLEnvWrapper envs, bit for bit; the batched feature transform equal to the single one."""

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from dataclasses import replace

from agents.rl.config import SHIPPED, TrainConfig
from agents.rl.features import Features
from agents.rl.reward import TRAIN_COST_CLIP, TrainingReward
from agents.rl.training import make_training_env, train, training_mixture
from agents.rl.vec_env import RLVecEnv, make_rl_vec_env
from example_plant import SPRING

OWN_ID = "example/CubicSpring-v0"
if OWN_ID not in gym.registry:
    nmpc_gym.register_plant_env(OWN_ID, SPRING)


@pytest.mark.parametrize("reward", ["env", "rate"])
@pytest.mark.parametrize("env_id", [*nmpc_gym.ENV_IDS, OWN_ID])
def test_native_batch_equals_dummy_vec_env(env_id, reward):
    from stable_baselines3.common.env_util import make_vec_env

    kw = {"duration": 0.5, **({"dynamics": "compiled"} if "Arm" in env_id else {})}
    features = Features.for_task(gym.make(env_id).unwrapped.task)
    r = TrainingReward(reward, cost_clip=TRAIN_COST_CLIP)
    dummy = make_vec_env(lambda: make_training_env(env_id, features=features, reward=r, **kw), n_envs=3, seed=7)
    native = make_rl_vec_env(env_id, 3, features, r, reference=training_mixture(env_id), **kw)
    native.seed(7)
    assert np.array_equal(dummy.reset(), native.reset())
    rng = np.random.default_rng(0)
    n_done = 0
    for _ in range(120):  # two episode ends per env
        a = rng.uniform(-1.5, 1.5, (3, native.action_space.shape[0])).astype(np.float32)
        (o1, r1, d1, i1), (o2, r2, d2, i2) = dummy.step(a), native.step(a)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and r1.dtype == r2.dtype and np.array_equal(d1, d2)
        for i in np.flatnonzero(d1):
            n_done += 1
            assert np.array_equal(i1[i]["terminal_observation"], i2[i]["terminal_observation"])
            assert i1[i]["TimeLimit.truncated"] == i2[i]["TimeLimit.truncated"]
            assert i1[i]["episode"]["l"] == i2[i]["episode"]["l"]
    assert n_done == 6


@pytest.mark.parametrize("history", [0, 3])
def test_batched_features_equal_single_trackers(history):
    env = gym.make("nmpc_gym/TwoLinkArm-v0")
    task = env.unwrapped.task
    spec = Features.for_task(task, history=history)
    batch, singles = spec.tracker(task, 3), [spec.tracker(task) for _ in range(3)]
    rng = np.random.default_rng(1)
    for t in range(50):
        X = rng.normal(size=(3, task.nx))
        R = rng.normal(size=(3, task.preview + 1, task.ny))
        F = batch.batch_features(X, R)
        A = rng.uniform(-2, 2, (3, task.nu))
        batch.batch_action(A)
        for i, tr in enumerate(singles):
            assert np.array_equal(F[i], tr.features(X[i], R[i]))
            tr.action(A[i])
        if t == 20:  # one stream restarts
            batch.reset(np.array([1]))
            singles[1].reset()
        if t == 30:  # and is stepped alone, as RLVecEnv steps the rows that reset
            rows = np.array([2])
            f = batch.batch_features(X[rows], R[rows], rows)
            assert np.array_equal(f[0], singles[2].features(X[2], R[2]))
            batch.batch_action(A[rows], rows)
            singles[2].action(A[2])
    assert np.any(batch.integral != 0)  # the integral feature was exercised (clip included: +-3)


def test_rl_vec_env_refuses_next_step_autoreset():
    venv = gym.make_vec("nmpc_gym/VanDerPol-v1", num_envs=2)
    with pytest.raises(ValueError, match="same_step"):
        RLVecEnv(venv.unwrapped, Features.for_task(venv.unwrapped.task))


def test_train_refuses_unknown_vec_env_and_env():
    with pytest.raises(ValueError, match=r"unknown vec_env 'subproc'; valid: \['native', 'dummy'\]"):
        replace(SHIPPED["ppo"], vec_env="subproc")
    with pytest.raises(ValueError, match="register_plant_env"):
        train("example/NoSuchPlant-v0")
    with pytest.raises(ValueError, match="config must be an agents.rl.config.TrainConfig"):
        train("nmpc_gym/VanDerPol-v1", {"algo": "ppo"})  # type: ignore[arg-type]
    assert isinstance(SHIPPED["ppo"], TrainConfig)


@pytest.mark.slow
def test_native_and_dummy_training_agree(tmp_path):
    """PPO through train(): the native batch and DummyVecEnv give the same validation curve (same seed)."""
    scores = {}
    for vec_env in ("native", "dummy"):
        ppo = SHIPPED["ppo"]
        config = replace(
            ppo,
            steps=2048,
            n_envs=4,
            eval_freq=1024,
            vec_env=vec_env,
            tolerance=None,  # the tolerance bonus runs on the native batch only
            hyperparameters={**ppo.hyperparameters, "n_steps": 256, "batch_size": 256},
        )
        meta = train("nmpc_gym/InvertedPendulum-v0", config, out=tmp_path / vec_env)
        scores[vec_env] = meta["validation_score"]
        assert meta["vec_env"] == vec_env
    assert scores["native"] == scores["dummy"] and len(scores["native"]) == 2


@pytest.mark.slow
def test_training_on_an_own_plant(tmp_path):
    ppo = SHIPPED["ppo"]
    hp = {**ppo.hyperparameters, "n_steps": 128, "batch_size": 256}
    meta = train(OWN_ID, replace(ppo, steps=1024, n_envs=8, eval_freq=1024, hyperparameters=hp), out=tmp_path)
    assert meta["env_id"] == OWN_ID and np.isfinite(meta["chosen_score"])

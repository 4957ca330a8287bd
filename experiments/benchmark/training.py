"""The ``training`` part: act() times of the pretrained PPO agents, and SAC training steps/s on each env.

SAC with the package's hyperparameters on each env next to SAC on Pendulum-v1, with the env's share of the
training time.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import nmpc_gym
from experiments.benchmark.acting import act_summary, agent_act_times
from experiments.benchmark.envs import REFERENCE_ENV


def bench_training(steps: int) -> dict:
    """SAC training steps/s on each env (through the RL wrapper) next to SAC on Pendulum-v1, same settings,
    and the share of the training time the env itself takes (env-only stepping of the same wrapper)."""
    import torch
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3 import SAC

    from agents.rl import HYPERPARAMS, make_training_env

    torch.set_num_threads(1)
    rows = {}
    for env_id in (REFERENCE_ENV,) + tuple(nmpc_gym.ENV_IDS):
        if env_id == REFERENCE_ENV:

            def make():
                return RescaleAction(gym.make(REFERENCE_ENV), np.float32(-1), np.float32(1))
        else:

            def make(e=env_id):
                return make_training_env(e)

        env = make()
        model = SAC("MlpPolicy", env, seed=0, device="cpu", **HYPERPARAMS["sac"])
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps)
        train_s = time.perf_counter() - t0
        env = make()
        env.reset(seed=0)
        a = env.action_space.sample() * 0.1
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        env_s = time.perf_counter() - t0
        rows[env_id] = {"train_steps_per_s": steps / train_s, "env_share": env_s / train_s}
    ref = rows[REFERENCE_ENV]["train_steps_per_s"]
    for row in rows.values():
        row["ratio"] = row["train_steps_per_s"] / ref
    return rows


def rl_act_times(episodes: int) -> dict:
    rows = {}
    for env_id in nmpc_gym.ENV_IDS:
        rows[f"ppo {env_id}"] = act_summary(*agent_act_times(env_id, "ppo", episodes))
    return rows


def measure_training(args: argparse.Namespace) -> dict:
    """The training part's record: the RL agents' act() times and the SAC training rows."""
    return {"rl_act": rl_act_times(args.episodes), "training": bench_training(args.train_steps)}


def show_training(results: dict) -> None:
    """The training part's tables."""
    for key, row in results["rl_act"].items():
        print(f"{key:40s} {row['p50_ms']:8.4f} {row['p95_ms']:8.4f} {row['max_ms']:8.3f}")  # no target
    print(f"\n{'SAC training on':34s} {'steps/s':>10s} {'ratio':>7s} {'env share':>10s}")
    for env_id, row in results["training"].items():
        print(f"{env_id:34s} {row['train_steps_per_s']:10.1f} {row['ratio']:7.2f} {row['env_share']:10.2%}")

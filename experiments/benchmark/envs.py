"""The ``envs`` part: single-env steps/s through ``gym.make`` against Gymnasium's ``Pendulum-v1`` in the same run.

Each env is stepped with a fixed action and reset when an episode ends (resets count, as for Pendulum-v1); the best
of ``--repeats`` timings is kept.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import nmpc_gym

REFERENCE_ENV = "Pendulum-v1"
# single envs against Pendulum-v1 in the same run (the batched env must not slow them down)
TARGETS = dict(zip(nmpc_gym.ENV_IDS, (1.5, 1.5, 0.55), strict=True))  # pendulum, Van der Pol, arm


def env_steps_per_second(env_id: str, steps: int, repeats: int, seed: int = 0) -> float:
    """Best-of-``repeats`` steps/s of one env through gym.make, resets included."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    action = np.asarray(0.1 * env.action_space.high, dtype=env.action_space.dtype)
    for _ in range(200):  # warm-up (JIT, caches)
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=seed)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()
        best = max(best, steps / (time.perf_counter() - t0))
    env.close()
    return best


def bench_envs(steps: int, repeats: int) -> dict:
    ref = env_steps_per_second(REFERENCE_ENV, steps, repeats)
    rows = {REFERENCE_ENV: {"steps_per_s": ref, "ratio": 1.0}}
    for env_id, target in TARGETS.items():
        sps = env_steps_per_second(env_id, steps, repeats)
        rows[env_id] = {"steps_per_s": sps, "ratio": sps / ref, "target_ratio": target, "ok": sps / ref >= target}
    return rows


def measure_envs(args: argparse.Namespace) -> dict:
    """The envs part's record: ``{"envs": rows}``."""
    return {"envs": bench_envs(args.steps, args.repeats)}


def show_envs(results: dict) -> None:
    """The envs part's table."""
    print(f"{'env':34s} {'steps/s':>10s} {'ratio':>7s} {'target':>7s}")
    for env_id, row in results["envs"].items():
        target = f">={row['target_ratio']:.2f}" if "target_ratio" in row else ""
        flag = "" if row.get("ok", True) else "  BELOW TARGET"
        print(f"{env_id:34s} {row['steps_per_s']:10.0f} {row['ratio']:7.2f} {target:>7s}{flag}")

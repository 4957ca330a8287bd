"""The ``vector`` part: the native batch against Gymnasium's SyncVectorEnv, its limit line and its memory.

The native batch (``gym.make_vec(id, N)``, N = 256 and 1024) against ``gym.make_vec(id, 256,
vectorization_mode="sync")``, env-steps/s under the same pre-drawn random actions (and Gymnasium's own
``benchmark_vector_step``), the pendulum against a bare compiled batched RK4 step of the same plant (the limit
line), and the traced peak memory of 4096 envs with preview 50.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import nmpc_gym

# the native batch: env-steps/s at these sizes >= VECTOR_TARGET x gym.make_vec(id, 256, "sync"); the
# pendulum at 1024 envs >= LIMIT_TARGET x a bare compiled batched RK4 step of the same plant (the limit line)
VECTOR_SIZES = (256, 1024)
VECTOR_TARGET = 100.0
LIMIT_TARGET = 0.3
MEMORY_ENVS, MEMORY_LIMIT_MB = 4096, 200.0


def bare_batched_rk4(env_id: str, n_envs: int, seconds: float) -> float:
    """Env-steps/s of the plant's compiled RK4 alone over a batch (no saturation, cost, observation or reset):
    the limit line of the native batch."""
    from numba import njit

    task = gym.make(env_id).unwrapped.task
    rk4 = task.plant.kernels.rk4_inplace

    @njit(cache=False)
    def step_all(X, U, p, h, nsub):
        n = X.shape[1]
        k1, k2, k3, k4, tmp = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        for i in range(X.shape[0]):
            rk4(X[i], U[i], p, h, nsub, k1, k2, k3, k4, tmp)

    X = np.tile(np.asarray(task.plant.nominal_state, float), (n_envs, 1)) + 0.01
    U = np.full((n_envs, task.nu), 0.1) * task.u_max
    p, h = task.params.to_array(), task.dt / task.substeps
    step_all(X, U, p, h, task.substeps)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step_all(X, U, p, h, task.substeps)
        calls += 1
    return calls * n_envs / (time.perf_counter() - t0)


def batch_memory_mb(env_id: str, n_envs: int, preview: int = 50) -> float:
    """Peak memory traced (numpy included) while making a batch, resetting it and stepping it 100 times."""
    import tracemalloc

    gym.make(env_id)  # imports and compiled kernels outside the measurement
    tracemalloc.start()
    env = gym.make_vec(env_id, num_envs=n_envs, preview=preview)
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape)
    for _ in range(100):
        env.step(a)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def vector_steps_per_second(env: gym.vector.VectorEnv, seconds: float, seed: int = 0) -> float:
    """Env-steps/s of a vector env (next-step autoreset: the steps that only reset an env are not counted, as in
    Gymnasium's ``benchmark_vector_step``) under random actions drawn before the timing (Box.sample of a batched
    space takes as long as the native batch's step)."""
    pool = [
        np.random.default_rng(seed + k).uniform(-1, 1, env.action_space.shape) * env.single_action_space.high
        for k in range(16)
    ]
    env.reset(seed=seed)
    env.step(pool[0])
    steps, k, done = 0, 0, np.zeros(env.num_envs, dtype=bool)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(pool[k % len(pool)])
        steps += env.num_envs - int(done.sum())
        done, k = term | trunc, k + 1
    return steps / (time.perf_counter() - t0)


def bench_vector(seconds: float) -> dict:
    """The native batch against Gymnasium's SyncVectorEnv (random actions drawn in advance; Gymnasium's own
    ``benchmark_vector_step`` too, which draws them with Box.sample inside the timing), the limit line and the
    memory of a 4096-env batch. The envs run their default task (the "random" reference family)."""
    from gymnasium.utils.performance import benchmark_vector_step

    rows: dict = {}
    for env_id in nmpc_gym.ENV_IDS:
        sync_env = gym.make_vec(env_id, num_envs=256, vectorization_mode="sync")
        sync = vector_steps_per_second(sync_env, seconds)
        row = {
            "sync_256_steps_per_s": sync,
            "gymnasium_helper_sync_256_steps_per_s": benchmark_vector_step(sync_env, seconds, seed=0),
        }
        for n in VECTOR_SIZES:
            env = gym.make_vec(env_id, num_envs=n)
            native = vector_steps_per_second(env, seconds)
            row[f"native_{n}_steps_per_s"] = native
            row[f"native_{n}_over_sync"] = native / sync
            row[f"gymnasium_helper_native_{n}_steps_per_s"] = benchmark_vector_step(env, seconds, seed=0)
        row["ok"] = all(row[f"native_{n}_over_sync"] >= VECTOR_TARGET for n in VECTOR_SIZES)
        rows[env_id] = row
    pendulum = nmpc_gym.ENV_IDS[0]
    limit = bare_batched_rk4(pendulum, 1024, seconds)
    rows["limit_line"] = {
        "env": pendulum,
        "n_envs": 1024,
        "bare_rk4_steps_per_s": limit,
        "native_over_bare": rows[pendulum]["native_1024_steps_per_s"] / limit,
        "target": LIMIT_TARGET,
    }
    rows["limit_line"]["ok"] = rows["limit_line"]["native_over_bare"] >= LIMIT_TARGET
    mem = {env_id: batch_memory_mb(env_id, MEMORY_ENVS) for env_id in nmpc_gym.ENV_IDS}
    rows["memory"] = {
        "n_envs": MEMORY_ENVS,
        "preview": 50,
        "peak_mb": mem,
        "limit_mb": MEMORY_LIMIT_MB,
        "ok": max(mem.values()) <= MEMORY_LIMIT_MB,
    }
    return rows


def measure_vector(args: argparse.Namespace) -> dict:
    """The vector part's record: ``{"vector": rows}``."""
    return {"vector": bench_vector(args.vector_seconds)}


def show_vector(results: dict) -> None:
    """The vector part's tables: the batches against sync, the limit line and the memory."""
    rows = results["vector"]
    print(
        f"\n{'batched env (benchmark_vector_step)':34s} {'sync 256':>10s} "
        + " ".join(f"{'native ' + str(n):>12s} {'ratio':>7s}" for n in VECTOR_SIZES)
        + f"  target >={VECTOR_TARGET:.0f}x"
    )
    for env_id in nmpc_gym.ENV_IDS:
        row = rows[env_id]
        print(
            f"{env_id:34s} {row['sync_256_steps_per_s']:10.0f} "
            + " ".join(
                f"{row[f'native_{n}_steps_per_s']:12.0f} {row[f'native_{n}_over_sync']:7.1f}" for n in VECTOR_SIZES
            )
            + ("" if row["ok"] else "  BELOW TARGET")
        )
    lim = rows["limit_line"]
    print(
        f"limit line: bare batched RK4 of the pendulum at 1024 envs {lim['bare_rk4_steps_per_s']:.0f} steps/s; "
        f"the native batch at {lim['native_over_bare']:.2f}x (target >= {LIMIT_TARGET})"
        + ("" if lim["ok"] else "  BELOW TARGET")
    )
    mem = rows["memory"]
    print(
        f"memory of {mem['n_envs']} envs, preview 50 (traced peak): "
        + ", ".join(f"{k.split('/')[1]} {v:.0f} MB" for k, v in mem["peak_mb"].items())
        + f" (limit {MEMORY_LIMIT_MB:.0f} MB)"
    )

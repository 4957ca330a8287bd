"""Speed benchmarks: env steps/s (against Gymnasium's Pendulum-v1 in the same run) and agent act() times.

    python scripts/benchmark.py [--only PART [PART ...]] [--steps 20000] [--repeats 5] [--json out.json]

PART: envs, vector, ppo, ppo-curves, agents, qp, cold, training, executors, resets, summary (all but
ppo-curves and summary by default: each takes about 25 min).
Envs: each is stepped through ``gym.make`` with a fixed action and reset when an episode ends (resets
count, as for Pendulum-v1); the best of ``--repeats`` timings is kept. Agents: every MPC/PID agent with
its default horizons closes the loop on each env for ``--episodes`` episodes of the "irregular_fixed"
reference (after one warm-up episode for the JIT); act() times are reported as p50 / p95 / max.
Cold start: each agent in a fresh process with an empty numba cache (``NUMBA_CACHE_DIR``): its construction
time (compilation happens there) and the worst act() of its first episode, which must stay below 1 ms,
next to the worst env.step() of that episode (the env compiles its kernels when it is made).
Training: act() times of the pretrained SAC agents, and SAC training steps/s with the package's
hyperparameters on each env next to SAC on Pendulum-v1, with the env's share of the training time.
Executors: episodes/s of a 540-episode sweep (PID and nMPC on the three envs, sine and random, seeds 0-14,
1 s episodes, a 4-point mismatch sweep of nMPC) on the local executor with 1 and 2 workers and on a local
Ray cluster with 2 CPUs (wall time from ray.init, which is reported apart with the shutdown: Ray's fixed
overhead); each in a fresh run directory.
Vector: the native batch (``gym.make_vec(id, N)``, N = 256 and 1024) against ``gym.make_vec(id, 256,
vectorization_mode="sync")``, env-steps/s under the same pre-drawn random actions (and Gymnasium's own
``benchmark_vector_step``), the pendulum against a bare compiled batched RK4 step of the same plant (the
limit line), and the traced peak memory of 4096 envs with preview 50. PPO: SB3 PPO training env-steps/s on
the arm with 32 and 256 envs, native batch against DummyVecEnv over single envs, same settings. PPO curves:
PPO through ``train()`` on the arm, native vs DummyVecEnv, 3 seeds (``--curve-steps``), validation curves.
Resets: µs per env of a batched reset (seeded, and unseeded as an autoreset draws) for each env and reference
family at N = 256 and 4096, the compiled resets against the per-env Python path they replaced
(``PerEnvResetVectorEnv``) in the same run (best of ``--repeats``), and the time to make and reset a 65 536-env
batch with each.
Summary: the former bootstrap_ci (kept here) against the new one, mean, median and IQM at
``--summary-old-n`` values, the new one alone at ``--summary-new-n``, the former read_rows against the new one
at ``--summary-old-rows`` rows, and read_rows + summary_markdown of a ``--summary-rows`` table with every metric
finite; each in a fresh process: wall and CPU time and the peak RSS above the process's after its imports.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np


import agents
import nmpc_gym
from nmpc_gym.references import FAMILIES
from nmpc_gym.evaluation.episode import rollout
from nmpc_gym.evaluation.metrics import episode_metrics
from nmpc_gym.evaluation.provenance import git_commit, versions

REFERENCE_ENV = "Pendulum-v1"
# single envs against Pendulum-v1 in the same run (the batched env must not slow them down)
TARGETS = dict(zip(nmpc_gym.ENV_IDS, (1.5, 1.5, 0.55), strict=True))  # pendulum, Van der Pol, arm
# the native batch: env-steps/s at these sizes >= VECTOR_TARGET x gym.make_vec(id, 256, "sync"); the
# pendulum at 1024 envs >= LIMIT_TARGET x a bare compiled batched RK4 step of the same plant (the limit line)
VECTOR_SIZES = (256, 1024)
VECTOR_TARGET = 100.0
LIMIT_TARGET = 0.3
MEMORY_ENVS, MEMORY_LIMIT_MB = 4096, 200.0
PPO_SPEED_TARGET = 1.5  # SB3 PPO per env step, native batch over DummyVecEnv, same hyperparameters
# an untuned PPO, fixed so that speed comparisons stay like for like: rollouts of 8192 env steps at every n_envs
PPO_BENCH = {
    "learning_rate": 3e-4,
    "batch_size": 2048,
    "n_epochs": 5,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
    "clip_range": 0.2,
    "policy_kwargs": {"net_arch": [128, 128], "log_std_init": -1.0},
}
PPO_ROLLOUT = 8192
# p50 act() targets [ms]: nMPC and SnMPC 0.1 on the SISO plants and 0.2 on the arm, PIDnMPC 0.03
# the CasADi real-time iteration rti 0.4 / 0.4 / 1.0 at N = 30, the compiled Gauss-Newton gnmpc
# 0.1 / 0.1 / 0.2 at N = 30; nlmpc (IPOPT) has no target
AGENT_TARGETS_MS = {
    "nmpc": (0.1, 0.1, 0.2),
    "snmpc": (0.1, 0.1, 0.2),
    "pidnmpc": (0.03, 0.03, 0.03),
    "rti": (0.4, 0.4, 1.0),
    "gnmpc": (0.1, 0.1, 0.2),
}
# compiled batched resets: µs per env of a reset, the compiled path against the per-env
# Python one it replaced (PerEnvResetVectorEnv) in the same run, at these batch sizes, and a 65 536-env build
RESET_SIZES = (256, 4096)
RESET_BUILD = 65536
RESET_REFERENCES = FAMILIES
RESET_TARGET_US = 10.0
PARTS = (
    "envs", "vector", "rig", "ppo", "ppo-curves", "agents", "qp", "cold", "training", "executors", "resets", "summary"
)  # fmt: skip
RIG_TARGET = 0.5  # a rig id keeps >= 0.5x its ideal env's steps/s, single and batched
RIG_BATCH = 256
OPT_IN = ("ppo-curves", "summary")  # parts only --only runs (each about 25 min)
BENCH_AGENTS = ("nmpc", "snmpc", "pidnmpc", "pid", "dmc", "gnmpc", "rti", "nlmpc")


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


def agent_act_times(
    env_id: str, name: str, episodes: int, seed: int = 0, **options: Any
) -> tuple[np.ndarray, np.ndarray]:
    """act() wall times [s] of one agent (with ``options``) over ``episodes`` closed-loop episodes (after a
    warm-up one), run by the harness's ``rollout``, and the machine's ``probe`` timed right after each act()."""
    env = gym.make(env_id, reference="irregular_fixed")
    agent = Probed(agents.make(name, env, **options))
    rollout(env, agent, seed=seed)  # warm-up, not counted
    agent.probes.clear()
    times = [rollout(env, agent, seed=seed + ep).compute_times for ep in range(1, episodes + 1)]
    return np.concatenate(times), np.array(agent.probes)


class Probed:
    """An agent that times ``probe()`` after each act() of the agent it wraps (in the same loop)."""

    def __init__(self, agent) -> None:
        self.agent, self.probes = agent, []

    @property
    def last_info(self) -> dict:
        return self.agent.last_info

    def reset(self, *, seed: int | None = None) -> None:
        self.agent.reset(seed=seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        u = self.agent.act(obs)
        self.probes.append(probe())
        return u


def act_summary(times_s: np.ndarray, probes_s: np.ndarray) -> dict:
    """p50 / p95 / max of the act() times, acts above 1 ms, and the same for the probe timed beside them."""
    t, q = times_s * 1e3, probes_s * 1e3
    return {
        "p50_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(t.max()),
        "over_1ms": int(np.sum(t > 1.0)),
        "acts": int(t.size),
        "probe_p50_ms": float(np.median(q)),
        "probe_max_ms": float(q.max()),
        "probe_over_1ms": int(np.sum(q > 1.0)),
    }


def bench_agents(episodes: int) -> dict:
    """act() times of every agent at its defaults on every env; where a plant's default horizon differs from
    the config's own (the horizon before per-plant defaults, ``agents.default_horizon``), also at that one,
    in the same run: ``<name> <env> config horizon N`` and ``new_over_config_p50`` (what the robustness costs)."""
    rows = {}
    for name in BENCH_AGENTS:
        for i, env_id in enumerate(nmpc_gym.ENV_IDS):
            row = act_summary(*agent_act_times(env_id, name, episodes))
            if name in AGENT_TARGETS_MS:
                row["target_p50_ms"] = AGENT_TARGETS_MS[name][i]
                row["ok"] = row["p50_ms"] <= row["target_p50_ms"]
            task = gym.make(env_id).unwrapped.task
            old, new = agents.default_horizon(name), agents.plant_horizon(name, task)
            row["horizon"] = new
            rows[f"{name} {env_id}"] = row
            if old is not None and new != old:
                before = act_summary(*agent_act_times(env_id, name, episodes, horizon=old))
                before["horizon"] = old
                rows[f"{name} {env_id} config horizon {old}"] = before
                row["new_over_config_p50"] = row["p50_ms"] / before["p50_ms"]
    return rows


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


def bench_ppo_config(n_envs: int, vec_env: str, steps: int, seed: int = 0) -> Any:
    """The benchmark's PPO: the shipped config (``agents.rl.config.SHIPPED["ppo"]``) with fixed untuned
    hyperparameters (``PPO_BENCH``, rollouts of ``PPO_ROLLOUT`` env steps), a constant learning rate and no
    tolerance bonus (which needs the native batch)."""
    from dataclasses import replace

    from agents.rl import SHIPPED

    return replace(
        SHIPPED["ppo"],
        steps=steps,
        n_envs=n_envs,
        vec_env=vec_env,
        seed=seed,
        hyperparameters={**PPO_BENCH, "n_steps": PPO_ROLLOUT // n_envs},
        lr_schedule="constant",
        tolerance=None,
    )


def _reset_batch(env_id: str, n_envs: int, old: bool, **kw: Any) -> gym.vector.VectorEnv:
    """A batch of ``env_id`` with the compiled resets or (``old``) the per-env Python path they replaced."""
    from nmpc_gym.envs.vector import PerEnvResetVectorEnv, TrackingVectorEnv

    spec = gym.spec(env_id)
    single = type(gym.make(env_id).unwrapped)
    return (PerEnvResetVectorEnv if old else TrackingVectorEnv)(n_envs, single=single, **{**spec.kwargs, **kw})


def reset_us_per_env(env: gym.vector.VectorEnv, seeded: bool, repeats: int) -> float:
    """Best-of-``repeats`` µs per env of ``env.reset`` with a new seed each time (``seeded``: every generator
    re-seeded) or without one (the generators continue: what an autoreset draws)."""
    env.reset(seed=0)
    best = np.inf
    for k in range(repeats):
        t0 = time.perf_counter()
        env.reset(seed=k + 1 if seeded else None)
        best = min(best, time.perf_counter() - t0)
    return best / env.num_envs * 1e6


def bench_resets(repeats: int) -> dict:
    """µs per env of a batched reset, compiled against the per-env Python path (``PerEnvResetVectorEnv``) in the
    same run: each env and reference family at RESET_SIZES envs, seeded and unseeded, and the build of a
    RESET_BUILD-env batch (construction and its first seeded reset) with the env's default task."""
    rows: dict = {"target_us_per_env": RESET_TARGET_US, "repeats": repeats}
    for env_id in nmpc_gym.ENV_IDS:
        for reference in RESET_REFERENCES:
            for n in RESET_SIZES:
                row: dict = {}
                for label, old in (("new", False), ("old", True)):
                    env = _reset_batch(env_id, n, old, reference=reference)
                    for mode in ("seeded", "unseeded"):
                        row[f"{label}_{mode}_us_per_env"] = reset_us_per_env(env, mode == "seeded", repeats)
                    del env
                for mode in ("seeded", "unseeded"):
                    row[f"{mode}_old_over_new"] = row[f"old_{mode}_us_per_env"] / row[f"new_{mode}_us_per_env"]
                row["ok"] = max(row["new_seeded_us_per_env"], row["new_unseeded_us_per_env"]) <= RESET_TARGET_US
                rows[f"{env_id} {reference} N={n}"] = row
        build: dict = {"n_envs": RESET_BUILD}
        for label, old in (("new", False), ("old", True)):
            t0 = time.perf_counter()
            env = _reset_batch(env_id, RESET_BUILD, old)
            env.reset(seed=0)
            build[f"{label}_s"] = time.perf_counter() - t0
            build[f"{label}_us_per_env"] = build[f"{label}_s"] / RESET_BUILD * 1e6
            del env
        build["old_over_new"] = build["old_s"] / build["new_s"]
        build["ok"] = build["new_us_per_env"] <= RESET_TARGET_US
        rows[f"{env_id} build"] = build
    return rows


def print_resets(rows: dict) -> None:
    """The resets part's table."""
    print(
        f"\n{'batched reset, us per env':44s} {'new seed':>9s} {'old seed':>9s} {'ratio':>7s} {'new auto':>9s} "
        f"{'old auto':>9s} {'ratio':>7s}  target <= {RESET_TARGET_US:g} us"
    )
    for key, row in rows.items():
        if not isinstance(row, dict) or "n_envs" in row:
            continue
        print(
            f"{key:44s} {row['new_seeded_us_per_env']:9.2f} {row['old_seeded_us_per_env']:9.1f} "
            f"{row['seeded_old_over_new']:7.1f} {row['new_unseeded_us_per_env']:9.2f} "
            f"{row['old_unseeded_us_per_env']:9.1f} {row['unseeded_old_over_new']:7.1f}"
            + ("" if row["ok"] else "  ABOVE TARGET")
        )
    for key, row in rows.items():
        if isinstance(row, dict) and "n_envs" in row:
            print(
                f"{key} ({row['n_envs']} envs, made and reset): new {row['new_s']:.2f} s "
                f"({row['new_us_per_env']:.2f} us/env), old {row['old_s']:.1f} s, {row['old_over_new']:.1f}x"
                + ("" if row["ok"] else "  ABOVE TARGET")
            )


def ppo_steps_per_second(env_id: str, n_envs: int, vec_env: str, steps: int, seed: int = 0) -> float:
    """SB3 PPO training env-steps/s (one torch thread) on the native batch or DummyVecEnv, same settings
    (``bench_ppo_config``; SB3's learn alone, no validation)."""
    import torch

    from agents.rl.training import build

    torch.set_num_threads(1)
    model = build(env_id, bench_ppo_config(n_envs, vec_env, steps, seed)).model
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - t0)


def bench_ppo(steps: int) -> dict:
    rows: dict = {}
    env_id = "nmpc_gym/TwoLinkArm-v0"
    for n in (32, 256):
        native = ppo_steps_per_second(env_id, n, "native", steps)
        dummy = ppo_steps_per_second(env_id, n, "dummy", steps)
        rows[f"{env_id} {n} envs"] = {
            "native_steps_per_s": native,
            "dummy_steps_per_s": dummy,
            "ratio": native / dummy,
            "target": PPO_SPEED_TARGET,
            "ok": native / dummy >= PPO_SPEED_TARGET,
        }
    return rows


def bench_ppo_curves(steps: int, seeds: tuple[int, ...] = (0, 1, 2)) -> dict:
    """PPO through ``train()`` on the arm with the native batch and with DummyVecEnv (same seeds and settings,
    32 envs): the validation curves (every 20k steps) and the wall time; the arm's single envs step Pinocchio,
    the batch its compiled closed form, so the two paths differ by round-off and then by chaos."""
    import tempfile

    from agents.rl import train

    from dataclasses import replace

    hp = bench_ppo_config(32, "native", steps).hyperparameters
    out: dict = {
        "env_id": "nmpc_gym/TwoLinkArm-v0",
        "n_envs": 32,
        "steps": steps,
        "hyperparameters": hp,
        "reward": "rate",
        "runs": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for vec_env in ("native", "dummy"):
            for seed in seeds:
                config = replace(bench_ppo_config(32, vec_env, steps, seed), eval_freq=20_000, checkpoint_freq=50_000)
                meta = train(out["env_id"], config, out=Path(tmp) / f"{vec_env}{seed}")
                out["runs"][f"{vec_env} seed {seed}"] = {
                    "timesteps": meta["validation_timesteps"],
                    "score": meta["validation_score"],
                    "train_wall_s": meta["train_wall_s"],
                    "steps_per_s": meta["steps_per_s"],
                }
    return out


def ppo_curves_figure(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    runs = curves["runs"]
    same = all(runs[k]["score"] == runs[k.replace("native", "dummy")]["score"] for k in runs if k.startswith("native"))
    for label, run in runs.items():
        ax.plot(
            run["timesteps"],
            run["score"],
            ls="-" if label.startswith("native") else "--",
            marker="o",
            ms=3,
            color=f"C{label.split()[-1]}",
            label=f"{label} ({run['steps_per_s']:.0f} steps/s with validation)",
        )
    ax.set_yscale("log")
    ax.set_xlabel("training env steps")
    ax.set_ylabel("validation RMSE / PID's (geo. mean)")
    ax.set_title(
        "PPO on the arm, 32 envs: native batch (solid) vs DummyVecEnv (dashed)" + (": equal scores" if same else ""),
        fontsize=9,
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


COLD_LIMIT_MS = 1.0  # no act() of the first episode on a cold cache may take longer
# the numba-compiled agents and SAC; rti/nlmpc compile nothing at act time (CasADi builds its solver at
# construction) and their solve times alone exceed 1 ms on the arm (see the agents part)
COLD_AGENTS = ("nmpc", "snmpc", "pidnmpc", "pid", "dmc", "gnmpc", "ppo", "ppo_residual")


_PROBE = np.random.default_rng(0).normal(size=(64, 64)), np.ones(64)


def probe() -> float:
    """Wall time [s] of a fixed few-microsecond workload (a 64 x 64 matrix-vector product and a sum), timed
    in the same loop as the agents: an outlier here is the machine's (scheduling, interrupts), not an agent's."""
    t0 = time.perf_counter()
    float(np.sum(_PROBE[0] @ _PROBE[1]))
    return time.perf_counter() - t0


def machine_jitter(samples: int = 30000) -> dict:
    """The machine's own outliers: a fixed ~0.1 ms numpy workload (20 products with a 120 x 120 matrix),
    timed ``samples`` times in this process; what an act of that size sees with no agent code at all."""
    M, v = np.random.default_rng(0).normal(size=(120, 120)), np.ones(120)
    times = np.empty(samples)
    for i in range(samples):
        t0 = time.perf_counter()
        x = v
        for _ in range(20):
            x = M @ x
            x = x / np.abs(x).max()
        times[i] = time.perf_counter() - t0
    t = times * 1e3
    return {
        "samples": samples,
        "p50_ms": float(np.median(t)),
        "p999_ms": float(np.percentile(t, 99.9)),
        "max_ms": float(t.max()),
        "over_1ms": int(np.sum(t > 1.0)),
    }


def cold_child(name: str) -> dict:
    """In a process with an empty numba cache: construction time and the worst act() of the first
    episode of agent ``name`` on every env (the "irregular" reference and a reference beyond the limits)."""
    rows = {}
    for env_id in nmpc_gym.ENV_IDS:
        for reference in ("irregular_fixed", "beyond limits"):
            if reference == "irregular_fixed":
                env = gym.make(env_id, reference=reference)
            else:  # 4x the irregular amplitude at 1.5 Hz: the constrained move runs from the first samples
                task = gym.make(env_id).unwrapped.task
                amp = 4.0 * np.asarray(task.plant.references.amplitude)
                env = gym.make(
                    env_id, reference=lambda t, op=task.operating_point, a=amp: op + a * np.sin(2 * np.pi * 1.5 * t)
                )
            t0 = time.perf_counter()
            agent = agents.make(name, env)
            build = time.perf_counter() - t0
            # its own loop, not rollout(): it also times every env.step() and a probe between the acts
            obs, _ = env.reset(seed=0)
            agent.reset(seed=0)
            worst, worst_step, worst_probe, done, k, at, over = 0.0, 0.0, 0.0, False, 0, 0, 0
            while not done:
                u = agent.act(obs)
                ct = agent.last_info["compute_time"]
                if ct > worst:
                    worst, at = ct, k
                over += ct > COLD_LIMIT_MS * 1e-3
                k += 1
                t1 = time.perf_counter()
                obs, _, term, trunc, _ = env.step(u)
                worst_step = max(worst_step, time.perf_counter() - t1)
                worst_probe = max(worst_probe, probe())
                done = term or trunc
            rows[f"{name} {env_id} {reference}"] = {
                "construct_s": build,
                "first_episode_max_ms": worst * 1e3,
                "env_step_max_ms": worst_step * 1e3,
                "probe_max_ms": worst_probe * 1e3,
                "worst_at_step": at,
                "acts_over_limit": over,
            }
    return rows


def cold_start() -> dict:
    """``cold_child`` for every agent, each in a fresh process with its own empty NUMBA_CACHE_DIR."""
    import os
    import subprocess
    import tempfile

    rows = {}
    for name in COLD_AGENTS:
        with tempfile.TemporaryDirectory() as cache:
            out = subprocess.run(
                [sys.executable, "-m", "experiments.benchmark", "--cold-child", name],
                cwd=Path(__file__).resolve().parents[1],
                capture_output=True,
                text=True,
                env={**os.environ, "NUMBA_CACHE_DIR": cache},
                check=True,
            )
        for key, row in json.loads(out.stdout.strip().splitlines()[-1]).items():
            row["ok"] = row["first_episode_max_ms"] < COLD_LIMIT_MS
            rows[key] = row
    return rows


def bench_qp_solvers() -> dict:
    """rti's act() on the arm ("irregular_fixed", a 3 s episode after a 1 s warm-up one) with each QP solver
    CasADi ships that rti offers: p50 / max, fallbacks (failed QPs) and the episode's nRMSE (a failing
    solver shows up there)."""
    from agents.nlmpc import QP_SOLVERS

    rows = {}
    env_id = nmpc_gym.ENV_IDS[2]
    for solver in QP_SOLVERS:
        agent = agents.make("rti", gym.make(env_id), qp_solver=solver)
        for duration in (1.0, 3.0):  # a warm-up episode, then the timed one
            ep = rollout(gym.make(env_id, reference="irregular_fixed", duration=duration), agent, seed=0)
        t, fallbacks, term = ep.compute_times * 1e3, int(ep.fallbacks.sum()), ep.terminated
        nrmse = episode_metrics(ep, step=False)["nrmse_worst"]
        rows[solver] = {
            "p50_ms": float(np.median(t)),
            "max_ms": float(t.max()),
            "fallbacks": fallbacks,
            "steps": len(t),
            "nrmse": float(nrmse),
            "terminated": bool(term),
        }
    return rows


def rl_act_times(episodes: int) -> dict:
    rows = {}
    for env_id in nmpc_gym.ENV_IDS:
        rows[f"ppo {env_id}"] = act_summary(*agent_act_times(env_id, "ppo", episodes))
    return rows


def bench_executors() -> dict:
    import shutil
    import tempfile

    from nmpc_gym.evaluation.executors import make_executor
    from nmpc_gym.evaluation.runner import evaluate
    from nmpc_gym.evaluation.study import Study, Sweep

    study = Study(
        envs=tuple(nmpc_gym.ENV_IDS),
        agents=("nmpc", "pid"),
        references=("sine", "random"),
        seeds=tuple(range(15)),
        sweeps=(Sweep("mismatch", (0.5, 0.8, 1.25, 2.0)),),
        duration=1.0,
    )
    config = study.config(agents)
    n = len(config.jobs())
    out: dict = {"episodes": n}
    for label, kind, workers in (
        ("local, 1 worker", "local", 1),
        ("local, 2 workers", "local", 2),
        ("ray, 2 CPUs", "ray", 2),
    ):
        tmp = Path(tempfile.mkdtemp())
        t0 = time.perf_counter()
        executor = make_executor(kind, workers)
        t_start = time.perf_counter() - t0
        evaluate(config, tmp / "run", agents.make, executor=executor)
        wall = time.perf_counter() - t0
        row = {"wall_s": wall, "episodes_per_s": n / wall}
        if kind == "ray":
            import ray

            t1 = time.perf_counter()
            ray.shutdown()
            row.update(ray_init_s=t_start, ray_shutdown_s=time.perf_counter() - t1)
        out[label] = row
        shutil.rmtree(tmp, ignore_errors=True)
    return out


# the summary in bounded memory. The earlier bootstrap_ci (scipy BCa, 9999 resamples in one
# batch, an n x (n - 1) jackknife) and read_rows (a dict of strings per row) are kept here as references,
# timed beside the new code in the same run at sizes where they still fit in memory.
SUMMARY_OLD_N = (2000, 10000)  # former bootstrap_ci: ~2.5 GB at 10k values (measured with tracemalloc)
SUMMARY_NEW_N = (100_000, 1_000_000)
SUMMARY_OLD_ROWS = 100_000  # former read_rows: a dict of strings per row
SUMMARY_ROWS = 1_000_000  # the n-row summary (read_rows + summary_markdown) of --summary-rows
SUMMARY_READ_ROWS = 1_000_000  # read_rows alone


def former_bootstrap_ci(values: np.ndarray, statistic: str = "mean") -> tuple[float, float, float]:
    """The earlier ``metrics.bootstrap_ci`` (scipy BCa in one batch), verbatim but for the argument checks: the
    reference the bounded-memory one is timed against."""
    import warnings

    from scipy.stats import DegenerateDataWarning, bootstrap

    from nmpc_gym.evaluation.metrics import STATISTICS

    func = STATISTICS[statistic]
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return np.nan, np.nan, np.nan
    est = float(func(a, axis=-1))
    if a.size == 1 or np.ptp(a) <= 1e-12 * max(1.0, abs(est)):
        return est, est, est
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)
        for method in ("BCa", "percentile"):
            ci = bootstrap(
                (a,), func, confidence_level=0.95, method=method, rng=np.random.default_rng(0)
            ).confidence_interval
            if np.isfinite(ci.low) and np.isfinite(ci.high):
                return est, float(ci.low), float(ci.high)
    return est, float(a.min()), float(a.max())


def former_read_rows(path: Path) -> list[dict[str, str]]:
    """The earlier ``report.read_rows``: ``csv.DictReader``'s dicts and a dict of the episode keys (the reference
    the compact one is timed against)."""
    import csv

    from nmpc_gym.evaluation.run_directory import row_key

    with open(Path(path) / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    seen: dict[str, int] = {}
    for n, row in enumerate(rows, start=2):
        key = row_key(row)
        if key in seen:
            raise ValueError(f"line {n} repeats line {seen[key]}")
        seen[key] = n
    return rows


def summary_table(path: Path, rows: int, seed: int = 0) -> Path:
    """A metrics.csv of ``rows`` episodes (pid and zero on Van der Pol, sine, seeds 0..rows/2 - 1) with every
    metric finite (lognormal), so the summary computes every interval it has: its worst case."""
    import csv

    from nmpc_gym.evaluation.run_directory import columns
    from nmpc_gym.evaluation.spec import Variant

    cols = columns(1, 1)
    rng = np.random.default_rng(seed)
    path.mkdir(parents=True, exist_ok=True)
    with open(path / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        fixed = {"env": "nmpc_gym/VanDerPol-v1", "reference": "sine", "failed": False, "error": "", "diverged": False}
        for start in range(0, rows, 10_000):
            m = min(10_000, rows - start)
            values = rng.lognormal(-3.0, 1.0, (m, len(cols)))
            for k in range(m):
                i = start + k
                agent = ("pid", "zero")[i % 2]
                own = {"agent": agent, "seed": i // 2, "spec": Variant(agent).to_json(), "steps": 50}
                w.writerow(
                    [
                        own.get(c, fixed.get(c, float(values[k, j]))) if c != "deadline_misses" else 0
                        for j, c in enumerate(cols)
                    ]
                )
    return path


def summary_child(task: dict) -> dict:
    """One measurement in this (fresh) process: wall and CPU time, and the peak RSS above the process's own
    after its imports and data (``resource.getrusage``)."""
    import resource

    from nmpc_gym.evaluation.metrics import bootstrap_ci
    from nmpc_gym.evaluation.report import read_rows, summary_markdown

    def rss_mb() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KB on Linux

    import scipy.stats  # noqa: F401 - imported before the baseline, as in a run's process

    values = np.random.default_rng(1).lognormal(-3.0, 1.0, task.get("n", 0))
    base = rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {}
    if task["what"] == "bootstrap":
        f = former_bootstrap_ci if task["impl"] == "old" else bootstrap_ci
        out["interval"] = list(f(values, statistic=task["statistic"]))
    elif task["what"] == "read_rows":
        out["rows"] = len((former_read_rows if task["impl"] == "old" else read_rows)(Path(task["path"])))
    else:
        rows = read_rows(Path(task["path"]))
        out["rows"], out["summary_chars"] = len(rows), len(summary_markdown(rows))
    out.update(
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        peak_rss_mb=rss_mb(),
        added_peak_mb=rss_mb() - base,
    )
    return out


def _in_child(task: dict) -> dict:
    import subprocess

    cmd = [sys.executable, "-m", "experiments.benchmark", "--summary-child", json.dumps(task)]
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root, check=False)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_summary(rows: int, old_n: tuple[int, ...], new_n: tuple[int, ...], old_rows: int) -> dict:
    """Old and new bootstrap_ci (mean, median, IQM) and read_rows beside each other, each in a fresh process,
    and the ``rows``-row summary (read_rows + summary_markdown) of a ``summary_table``."""
    import shutil
    import tempfile

    out: dict[str, Any] = {"bootstrap": {}, "read_rows": {}}
    for n in old_n:
        for statistic in ("mean", "median", "iqm"):
            old = _in_child({"what": "bootstrap", "impl": "old", "n": n, "statistic": statistic})
            new = _in_child({"what": "bootstrap", "impl": "new", "n": n, "statistic": statistic})
            row = {"old": old, "new": new}
            if "error" not in old and "error" not in new:
                row["old_over_new_peak"] = old["added_peak_mb"] / max(new["added_peak_mb"], 1.0)
                row["old_over_new_cpu"] = old["cpu_s"] / new["cpu_s"]
                row["same_interval"] = old["interval"] == new["interval"]
            out["bootstrap"][f"{statistic} n={n}"] = row
    for n in new_n:
        out["bootstrap"][f"mean n={n}"] = {
            "new": _in_child({"what": "bootstrap", "impl": "new", "n": n, "statistic": "mean"})
        }
    tmp = Path(tempfile.mkdtemp())
    try:
        small = summary_table(tmp / "small", old_rows)
        old = _in_child({"what": "read_rows", "impl": "old", "path": str(small)})
        new = _in_child({"what": "read_rows", "impl": "new", "path": str(small)})
        out["read_rows"][f"rows={old_rows}"] = {"old": old, "new": new}
        if "error" not in old and "error" not in new:
            out["read_rows"][f"rows={old_rows}"]["old_over_new_peak"] = old["added_peak_mb"] / new["added_peak_mb"]
        big = summary_table(tmp / "big", max(rows, SUMMARY_READ_ROWS))
        read = _in_child({"what": "read_rows", "impl": "new", "path": str(big)})
        out["read_rows"][f"rows={max(rows, SUMMARY_READ_ROWS)}"] = {"new": read}
        table = big if rows >= SUMMARY_READ_ROWS else summary_table(tmp / "summary", rows)
        out["summary"] = {f"rows={rows}": _in_child({"what": "summary", "path": str(table)})}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def print_summary(res: dict) -> None:
    print(f"\n{'summary part':34s} {'impl':>5s} {'wall s':>8s} {'cpu s':>8s} {'peak MB':>8s} {'added MB':>9s}")
    for section in ("bootstrap", "read_rows", "summary"):
        for key, row in res.get(section, {}).items():
            for impl in ("old", "new"):
                m = row.get(impl) if impl in row else (row if impl == "new" and section == "summary" else None)
                if m is None:
                    continue
                if "error" in m:
                    print(f"{section + ' ' + key:34s} {impl:>5s} error: {m['error']}")
                    continue
                print(
                    f"{section + ' ' + key:34s} {impl:>5s} {m['wall_s']:8.2f} {m['cpu_s']:8.2f} "
                    f"{m['peak_rss_mb']:8.0f} {m['added_peak_mb']:9.0f}"
                    + (f"  same interval: {row['same_interval']}" if impl == "new" and "same_interval" in row else "")
                )


def run_envs(args: argparse.Namespace, results: dict) -> None:
    """The envs part: measure, print, add to ``results``."""
    results["envs"] = bench_envs(args.steps, args.repeats)
    print(f"{'env':34s} {'steps/s':>10s} {'ratio':>7s} {'target':>7s}")
    for env_id, row in results["envs"].items():
        target = f">={row['target_ratio']:.2f}" if "target_ratio" in row else ""
        flag = "" if row.get("ok", True) else "  BELOW TARGET"
        print(f"{env_id:34s} {row['steps_per_s']:10.0f} {row['ratio']:7.2f} {target:>7s}{flag}")


def run_vector(args: argparse.Namespace, results: dict) -> None:
    """The vector part: measure, print, add to ``results``."""
    results["vector"] = rows = bench_vector(args.vector_seconds)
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


def bench_rig(steps: int, repeats: int, seconds: float) -> dict:
    """Each rig id against its ideal env in the same run: the single env (``env_steps_per_second``) and the native
    batch of ``RIG_BATCH`` envs (``vector_steps_per_second``), ideal first, each rig drawn per episode."""
    rows: dict = {}
    for rig_id in nmpc_gym.RIG_IDS:
        ideal_id = nmpc_gym.IDEAL_OF[rig_id]
        single = {k: env_steps_per_second(k, steps, repeats) for k in (ideal_id, rig_id)}
        batch = {}
        for k in (ideal_id, rig_id):
            env = gym.make_vec(k, num_envs=RIG_BATCH, vectorization_mode="vector_entry_point")
            batch[k] = max(vector_steps_per_second(env, seconds) for _ in range(2))
            env.close()
        rs, rb = single[rig_id] / single[ideal_id], batch[rig_id] / batch[ideal_id]
        rows[rig_id] = {
            "ideal_single_steps_per_s": single[ideal_id], "rig_single_steps_per_s": single[rig_id],
            "single_ratio": rs, "ideal_batch_steps_per_s": batch[ideal_id], "rig_batch_steps_per_s": batch[rig_id],
            "batch_ratio": rb, "batch_envs": RIG_BATCH, "target_ratio": RIG_TARGET,
            "ok": rs >= RIG_TARGET and rb >= RIG_TARGET,
        }  # fmt: skip
    return rows


def run_rig(args: argparse.Namespace, results: dict) -> None:
    """The rig part: measure, print, add to ``results``."""
    results["rig"] = rows = bench_rig(args.steps, args.repeats, args.vector_seconds)
    print(f"\n{'rig id against its ideal env':34s} {'single':>8s} {'batch ' + str(RIG_BATCH):>10s}  target")
    for rig_id, row in rows.items():
        print(
            f"{rig_id:34s} {row['single_ratio']:8.2f} {row['batch_ratio']:10.2f}  >={RIG_TARGET}"
            + ("" if row["ok"] else "  BELOW TARGET")
        )


def run_ppo(args: argparse.Namespace, results: dict) -> None:
    """The ppo part: measure, print, add to ``results``."""
    results["ppo"] = bench_ppo(args.ppo_steps)
    print(f"\n{'SB3 PPO (arm, 1 thread)':34s} {'native/s':>10s} {'dummy/s':>10s} {'ratio':>7s}")
    for key, row in results["ppo"].items():
        print(
            f"{key:34s} {row['native_steps_per_s']:10.0f} {row['dummy_steps_per_s']:10.0f} {row['ratio']:7.2f}"
            + ("" if row["ok"] else "  BELOW TARGET")
        )


def run_agents(args: argparse.Namespace, results: dict) -> None:
    """The agents part: measure, print, add to ``results``."""
    results["agents"] = bench_agents(args.episodes)
    print(
        f"\n{'agent env':40s} {'p50 ms':>8s} {'p95 ms':>8s} {'max ms':>8s} {'target':>8s} {'>1 ms':>6s} "
        f"{'probe max':>9s} {'probe >1 ms':>11s}"
    )
    for key, row in results["agents"].items():
        target = f"<={row['target_p50_ms']:.2f}" if "target_p50_ms" in row else ""
        flag = "" if row.get("ok", True) else "  ABOVE TARGET"
        print(
            f"{key:40s} {row['p50_ms']:8.4f} {row['p95_ms']:8.4f} {row['max_ms']:8.3f} {target:>8s} "
            f"{row['over_1ms']:6d} {row['probe_max_ms']:9.3f} {row['probe_over_1ms']:11d}{flag}"
        )
    rows = results["agents"]
    for env in nmpc_gym.ENV_IDS:  # gnmpc at least 4x faster than the CasADi RTI in the same run
        ratio = rows[f"rti {env}"]["p50_ms"] / rows[f"gnmpc {env}"]["p50_ms"]
        results.setdefault("rti_over_gnmpc_p50", {})[env] = ratio
        print(f"rti / gnmpc p50 on {env}: {ratio:.2f}x")


def run_qp(args: argparse.Namespace, results: dict) -> None:
    """The qp part: measure, print, add to ``results``."""
    results["qp_solvers"] = bench_qp_solvers()
    print(f"\n{'rti QP solver (arm)':20s} {'p50 ms':>8s} {'max ms':>8s} {'fallbacks':>10s} {'nRMSE':>8s}")
    for solver, row in results["qp_solvers"].items():
        print(
            f"{solver:20s} {row['p50_ms']:8.3f} {row['max_ms']:8.2f} {row['fallbacks']:5d}/{row['steps']:<4d} "
            f"{row['nrmse']:8.4f}{'  terminated' if row['terminated'] else ''}"
        )


def run_cold(args: argparse.Namespace, results: dict) -> None:
    """The cold part: measure, print, add to ``results``."""
    jitter = results["machine_jitter"] = machine_jitter()
    print(
        f"\nmachine: a fixed {jitter['p50_ms']:.3f} ms workload x {jitter['samples']}: p99.9 "
        f"{jitter['p999_ms']:.3f} ms, max {jitter['max_ms']:.2f} ms, {jitter['over_1ms']} above 1 ms"
    )
    results["cold_start"] = cold_start()
    print(
        f"\n{'cold cache: agent env reference':62s} {'build s':>8s} {'max act ms':>11s} {'at step':>8s} "
        f"{'acts > 1 ms':>11s} {'max step ms':>12s} {'max probe ms':>12s}"
    )
    for key, row in results["cold_start"].items():
        flag = "" if row["ok"] else f"  ABOVE {COLD_LIMIT_MS} ms"
        print(
            f"{key:62s} {row['construct_s']:8.2f} {row['first_episode_max_ms']:11.3f} {row['worst_at_step']:8d} "
            f"{row['acts_over_limit']:11d} {row['env_step_max_ms']:12.3f} {row['probe_max_ms']:12.3f}{flag}"
        )


def run_training(args: argparse.Namespace, results: dict) -> None:
    """The training part: measure, print, add to ``results``."""
    results["rl_act"] = rl_act_times(args.episodes)
    for key, row in results["rl_act"].items():
        print(f"{key:40s} {row['p50_ms']:8.4f} {row['p95_ms']:8.4f} {row['max_ms']:8.3f}")  # no target
    results["training"] = bench_training(args.train_steps)
    print(f"\n{'SAC training on':34s} {'steps/s':>10s} {'ratio':>7s} {'env share':>10s}")
    for env_id, row in results["training"].items():
        print(f"{env_id:34s} {row['train_steps_per_s']:10.1f} {row['ratio']:7.2f} {row['env_share']:10.2%}")


def run_executors(args: argparse.Namespace, results: dict) -> None:
    """The executors part: measure, print, add to ``results``."""
    results["executors"] = bench_executors()
    print(
        f"\n{'executor (' + str(results['executors']['episodes']) + ' episodes)':34s} {'wall s':>8s} "
        f"{'episodes/s':>11s}"
    )
    for label, row in results["executors"].items():
        if isinstance(row, dict):
            extra = (
                f"  (Ray start {row['ray_init_s']:.1f} s, shutdown {row['ray_shutdown_s']:.1f} s)"
                if "ray_init_s" in row
                else ""
            )
            print(f"{label:34s} {row['wall_s']:8.1f} {row['episodes_per_s']:11.1f}{extra}")


def run_resets(args: argparse.Namespace, results: dict) -> None:
    """The resets part: measure, print, add to ``results``."""
    results["resets"] = bench_resets(args.repeats)
    print_resets(results["resets"])


def run_summary(args: argparse.Namespace, results: dict) -> None:
    """The summary part: measure, print, add to ``results``."""
    results["summary"] = bench_summary(
        args.summary_rows, tuple(args.summary_old_n), tuple(args.summary_new_n), args.summary_old_rows
    )
    print_summary(results["summary"])


def run_ppo_curves(args: argparse.Namespace, results: dict) -> None:
    """The ppo-curves part: measure, print, add to ``results``."""
    results["ppo_curves"] = curves = bench_ppo_curves(args.curve_steps)
    for label, run in curves["runs"].items():
        print(
            f"{label:18s} {run['steps_per_s']:8.0f} steps/s  validation " + " ".join(f"{s:.3f}" for s in run["score"])
        )
    if args.figure is not None:
        ppo_curves_figure(curves, args.figure)


RUNS = {
    "envs": run_envs,
    "vector": run_vector,
    "rig": run_rig,
    "ppo": run_ppo,
    "agents": run_agents,
    "qp": run_qp,
    "cold": run_cold,
    "training": run_training,
    "executors": run_executors,
    "resets": run_resets,
    "summary": run_summary,
    "ppo-curves": run_ppo_curves,
}  # in the order they run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="steps per timing (default 20000)")
    parser.add_argument("--repeats", type=int, default=5, help="timings per env; the best is kept (default 5)")
    parser.add_argument("--episodes", type=int, default=3, help="timed episodes per agent and env (default 3)")
    parser.add_argument("--only", nargs="+", choices=PARTS, default=None, help="run these parts only")
    parser.add_argument("--cold-child", default=None, help=argparse.SUPPRESS)  # internal: one cold-start process
    parser.add_argument("--summary-child", default=None, help=argparse.SUPPRESS)  # internal: one summary measurement
    parser.add_argument(
        "--summary-rows",
        type=int,
        default=SUMMARY_ROWS,
        help=f"rows of the summary part's table (default {SUMMARY_ROWS})",
    )
    parser.add_argument(
        "--summary-old-n",
        nargs="+",
        type=int,
        default=list(SUMMARY_OLD_N),
        help=f"values of the old-against-new bootstrap_ci timings (default {list(SUMMARY_OLD_N)})",
    )
    parser.add_argument(
        "--summary-new-n",
        nargs="+",
        type=int,
        default=list(SUMMARY_NEW_N),
        help=f"values of the new bootstrap_ci alone (default {list(SUMMARY_NEW_N)})",
    )
    parser.add_argument(
        "--summary-old-rows",
        type=int,
        default=SUMMARY_OLD_ROWS,
        help=f"rows of the old-against-new read_rows timing (default {SUMMARY_OLD_ROWS})",
    )
    parser.add_argument("--train-steps", type=int, default=3000, help="SAC steps per training timing (default 3000)")
    parser.add_argument("--vector-seconds", type=float, default=3.0, help="seconds per batched-env timing (default 3)")
    parser.add_argument("--ppo-steps", type=int, default=65536, help="PPO steps per training timing (default 65536)")
    parser.add_argument(
        "--curve-steps",
        type=int,
        default=200_000,
        help="PPO steps per learning curve of --only ppo-curves (default 200000)",
    )
    parser.add_argument("--figure", type=Path, default=None, help="with ppo-curves: write the curves' figure here")
    parser.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    parser.add_argument(
        "--merge",
        action="store_true",
        help="with --json and --only: replace only the parts run in an existing JSON file; the run's provenance "
        "goes into its 'merged' list beside the file's own (which the other parts keep)",
    )
    return parser


def recorded_argv(argv: list[str]) -> list[str]:
    """The command line as the JSON records it: a path relative to the checkout, or its file name if it lies
    outside (a temporary file), never a machine path."""
    root = Path(__file__).resolve().parents[1]
    out = []
    for a in argv:
        p = Path(a)
        if p.is_absolute():
            a = str(p.resolve().relative_to(root)) if p.resolve().is_relative_to(root) else p.name
        out.append(a)
    return out


def write_results(path: Path, results: dict, merge: bool) -> None:
    """Write ``results`` to ``path``; with ``merge``, into the file's record (its other parts kept)."""
    if merge and path.is_file():
        provenance = {k: results.pop(k) for k in ("versions", "git", "machine", "argv")}
        merged = json.loads(path.read_text())
        # an earlier merged run whose parts this one replaces all describes nothing left in the file
        earlier = [m for m in merged.get("merged", []) if not set(m.get("parts", ())) <= set(results)]
        merged["merged"] = [*earlier, {**provenance, "parts": sorted(results)}]
        results = {**merged, **results}
    path.write_text(json.dumps(results, indent=2))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.cold_child is not None:
        print(json.dumps(cold_child(args.cold_child)))
        return 0
    if args.summary_child is not None:
        print(json.dumps(summary_child(json.loads(args.summary_child))))
        return 0
    if args.steps < 1 or args.repeats < 1 or args.episodes < 1:
        parser.error("--steps, --repeats and --episodes must be >= 1")
    results: dict = {
        "versions": versions(),
        "git": git_commit(),
        "machine": platform.platform(),
        "argv": recorded_argv(sys.argv[1:] if argv is None else list(argv)),
    }
    for part, run in RUNS.items():
        if args.only is None and part not in OPT_IN or args.only is not None and part in args.only:
            run(args, results)
    if args.json is not None:
        write_results(args.json, results, args.merge)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

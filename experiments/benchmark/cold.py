"""The ``cold`` part: each agent in a fresh process with an empty numba cache (``NUMBA_CACHE_DIR``).

Its construction time (compilation happens there) and the worst act() of its first episode, which must stay below
1 ms, next to the worst env.step() of that episode (the env compiles its kernels when it is made) and a probe
workload timed in the same loop; the machine's own outliers (``machine_jitter``) beside them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np

import agents
import nmpc_gym
from experiments.benchmark.acting import probe
from experiments.benchmark.record import ROOT

COLD_LIMIT_MS = 1.0  # no act() of the first episode on a cold cache may take longer
# the numba-compiled agents and SAC; rti/nlmpc compile nothing at act time (CasADi builds its solver at
# construction) and their solve times alone exceed 1 ms on the arm (see the agents part)
COLD_AGENTS = ("nmpc", "snmpc", "pidnmpc", "pid", "dmc", "gnmpc", "ppo", "ppo_residual")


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
                cwd=ROOT,
                capture_output=True,
                text=True,
                env={**os.environ, "NUMBA_CACHE_DIR": cache},
                check=True,
            )
        for key, row in json.loads(out.stdout.strip().splitlines()[-1]).items():
            row["ok"] = row["first_episode_max_ms"] < COLD_LIMIT_MS
            rows[key] = row
    return rows


def measure_cold(args: argparse.Namespace) -> dict:
    """The cold part's record: the machine's jitter and the cold starts."""
    return {"machine_jitter": machine_jitter(), "cold_start": cold_start()}


def show_cold(results: dict) -> None:
    """The cold part's lines: the machine's jitter and the cold-start table."""
    jitter = results["machine_jitter"]
    print(
        f"\nmachine: a fixed {jitter['p50_ms']:.3f} ms workload x {jitter['samples']}: p99.9 "
        f"{jitter['p999_ms']:.3f} ms, max {jitter['max_ms']:.2f} ms, {jitter['over_1ms']} above 1 ms"
    )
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

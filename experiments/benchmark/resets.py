"""The ``resets`` part: µs per env of a batched reset, the compiled resets against the per-env Python path.

Seeded, and unseeded as an autoreset draws, for each env and reference family at N = 256 and 4096, the compiled
resets against the per-env Python path they replaced (``PerEnvResetVectorEnv``) in the same run (best of
``--repeats``), and the time to make and reset a 65 536-env batch with each.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.references import FAMILIES

# compiled batched resets: µs per env of a reset, the compiled path against the per-env
# Python one it replaced (PerEnvResetVectorEnv) in the same run, at these batch sizes, and a 65 536-env build
RESET_SIZES = (256, 4096)
RESET_BUILD = 65536
RESET_REFERENCES = FAMILIES
RESET_TARGET_US = 10.0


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


def measure_resets(args: argparse.Namespace) -> dict:
    """The resets part's record: ``{"resets": rows}``."""
    return {"resets": bench_resets(args.repeats)}


def show_resets(results: dict) -> None:
    """The resets part's tables: per reference family and batch size, then the large builds."""
    rows = results["resets"]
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

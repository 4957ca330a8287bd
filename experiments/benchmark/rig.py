"""The ``rig`` part: each rig id against its ideal env in the same run, the single env and the native batch."""

from __future__ import annotations

import argparse

import gymnasium as gym

import nmpc_gym
from experiments.benchmark.envs import env_steps_per_second
from experiments.benchmark.vector import vector_steps_per_second

RIG_TARGET = 0.5  # a rig id keeps >= 0.5x its ideal env's steps/s, single and batched (the rig issue)
RIG_BATCH = 256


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


def measure_rig(args: argparse.Namespace) -> dict:
    """The rig part's record: ``{"rig": rows}``."""
    return {"rig": bench_rig(args.steps, args.repeats, args.vector_seconds)}


def show_rig(results: dict) -> None:
    """The rig part's table."""
    print(f"\n{'rig id against its ideal env':34s} {'single':>8s} {'batch ' + str(RIG_BATCH):>10s}  target")
    for rig_id, row in results["rig"].items():
        print(
            f"{rig_id:34s} {row['single_ratio']:8.2f} {row['batch_ratio']:10.2f}  >={RIG_TARGET}"
            + ("" if row["ok"] else "  BELOW TARGET")
        )

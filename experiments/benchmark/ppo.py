"""The ``ppo`` and ``ppo-curves`` parts: SB3 PPO on the arm, the native batch against DummyVecEnv over single envs.

PPO: training env-steps/s with 32 and 256 envs, same settings. PPO curves: PPO through ``train()``, native vs
DummyVecEnv, 3 seeds (``--curve-steps``), the validation curves (a figure with ``--figure``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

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


def measure_ppo(args: argparse.Namespace) -> dict:
    """The ppo part's record: ``{"ppo": rows}``."""
    return {"ppo": bench_ppo(args.ppo_steps)}


def show_ppo(results: dict) -> None:
    """The ppo part's table."""
    print(f"\n{'SB3 PPO (arm, 1 thread)':34s} {'native/s':>10s} {'dummy/s':>10s} {'ratio':>7s}")
    for key, row in results["ppo"].items():
        print(
            f"{key:34s} {row['native_steps_per_s']:10.0f} {row['dummy_steps_per_s']:10.0f} {row['ratio']:7.2f}"
            + ("" if row["ok"] else "  BELOW TARGET")
        )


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


def measure_ppo_curves(args: argparse.Namespace) -> dict:
    """The ppo-curves part's record (``{"ppo_curves": curves}``), and its figure if ``--figure`` names one."""
    curves = bench_ppo_curves(args.curve_steps)
    if args.figure is not None:
        ppo_curves_figure(curves, args.figure)
    return {"ppo_curves": curves}


def show_ppo_curves(results: dict) -> None:
    """The ppo-curves part's lines: each run's speed and validation scores."""
    for label, run in results["ppo_curves"]["runs"].items():
        print(
            f"{label:18s} {run['steps_per_s']:8.0f} steps/s  validation " + " ".join(f"{s:.3f}" for s in run["score"])
        )

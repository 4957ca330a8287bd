"""Speed benchmarks: env steps/s against Gymnasium's Pendulum-v1 measured in the same run.

    python scripts/benchmark.py [--envs] [--steps 20000] [--repeats 5] [--json out.json]

Each env is stepped through ``gym.make`` with a fixed mid-range action and reset when an episode ends
(so resets count, as for Pendulum-v1); the best of ``--repeats`` timings is kept.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import nmpc_gym  # noqa: E402

REFERENCE_ENV = "Pendulum-v1"
TARGETS = {"nmpc_gym/InvertedPendulum-v0": 0.7, "nmpc_gym/VanDerPol-v0": 0.7, "nmpc_gym/TwoLinkArm-v0": 0.4}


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="steps per timing (default 20000)")
    parser.add_argument("--repeats", type=int, default=5, help="timings per env; the best is kept (default 5)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    results = {"envs": bench_envs(args.steps, args.repeats),
               "versions": {"python": platform.python_version(), "numpy": np.__version__,
                            "gymnasium": gym.__version__, "nmpc_gym": nmpc_gym.__version__},
               "machine": platform.platform()}
    print(f"{'env':34s} {'steps/s':>10s} {'ratio':>7s} {'target':>7s}")
    for env_id, row in results["envs"].items():
        target = f">={row['target_ratio']:.2f}" if "target_ratio" in row else ""
        flag = "" if row.get("ok", True) else "  BELOW TARGET"
        print(f"{env_id:34s} {row['steps_per_s']:10.0f} {row['ratio']:7.2f} {target:>7s}{flag}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

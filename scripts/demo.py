"""Demo: run one seeded episode of every nmpc_gym env and save what happened.

    python scripts/demo.py [--out runs/demo] [--seed 0] [--reference irregular]

Each env is driven by a seeded random policy (the controllers come with the agents); the script
prints the return and tracking RMSE per env and writes the trajectory (.npz) and a rendered frame (.png).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import nmpc_gym  # noqa: E402


def run_episode(env_id: str, reference: str, seed: int) -> tuple[dict, np.ndarray, dict[str, np.ndarray]]:
    env = gym.make(env_id, reference=reference, render_mode="rgb_array")
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    ys, rs, us, ret = [info["output"]], [info["reference"]], [], 0.0
    t0 = time.perf_counter()
    done = False
    while not done:
        u = 0.3 * env.action_space.sample()
        obs, reward, terminated, truncated, info = env.step(u)
        ys.append(info["output"])
        rs.append(info["reference"])
        us.append(u)
        ret += reward
        done = terminated or truncated
    wall = time.perf_counter() - t0
    frame = env.render()
    env.close()
    y, r = np.array(ys), np.array(rs)
    summary = {"env": env_id, "steps": len(us), "return": ret, "rmse": float(np.sqrt(np.mean((y - r) ** 2))),
               "terminated": bool(terminated), "wall_s": wall}
    return summary, frame, {"output": y, "reference": r, "action": np.array(us)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference", default="irregular")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{'env':32s} {'steps':>6s} {'return':>10s} {'rmse':>8s} {'wall [s]':>9s}")
    for env_id in nmpc_gym.ENV_IDS:
        summary, frame, data = run_episode(env_id, args.reference, args.seed)
        stem = env_id.split("/")[1]
        np.savez_compressed(args.out / f"{stem}.npz", **data, seed=args.seed)
        try:
            import matplotlib.pyplot as plt

            plt.imsave(args.out / f"{stem}.png", frame)
        except ImportError:
            np.save(args.out / f"{stem}_frame.npy", frame)
        print(f"{env_id:32s} {summary['steps']:6d} {summary['return']:10.2f} {summary['rmse']:8.3f} "
              f"{summary['wall_s']:9.3f}")
    print(f"trajectories and frames written to {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

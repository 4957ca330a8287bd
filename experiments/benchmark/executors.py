"""The ``executors`` part: episodes/s of one sweep on the local executor (1 and 2 workers) and on a local Ray.

A 540-episode sweep (PID and nMPC on the three envs, sine and random, seeds 0-14, 1 s episodes, a 4-point
mismatch sweep of nMPC) on the local executor with 1 and 2 workers and on a local Ray cluster with 2 CPUs (wall
time from ray.init, which is reported apart with the shutdown: Ray's fixed overhead); each in a fresh run
directory.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import agents
import nmpc_gym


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


def measure_executors(args: argparse.Namespace) -> dict:
    """The executors part's record: ``{"executors": rows}``."""
    return {"executors": bench_executors()}


def show_executors(results: dict) -> None:
    """The executors part's table."""
    rows = results["executors"]
    print(f"\n{'executor (' + str(rows['episodes']) + ' episodes)':34s} {'wall s':>8s} {'episodes/s':>11s}")
    for label, row in rows.items():
        if isinstance(row, dict):
            extra = (
                f"  (Ray start {row['ray_init_s']:.1f} s, shutdown {row['ray_shutdown_s']:.1f} s)"
                if "ray_init_s" in row
                else ""
            )
            print(f"{label:34s} {row['wall_s']:8.1f} {row['episodes_per_s']:11.1f}{extra}")

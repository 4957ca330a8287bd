"""The benchmark's command line: its parts in the order they run, the parser and ``main``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from experiments.benchmark import acting, cold, envs, executors, ppo, resets, rig, summary, training, vector
from experiments.benchmark.record import provenance, write_results


@dataclass(frozen=True)
class Part:
    """One part of the benchmark: ``measure(args)`` returns its entries of the record, ``show(results)`` prints
    them (from a fresh run or a recorded file alike)."""

    measure: Callable[[argparse.Namespace], dict]
    show: Callable[[dict], None]
    keys: tuple[str, ...]  # the record's entries it writes


RUNS = {
    "envs": Part(envs.measure_envs, envs.show_envs, ("envs",)),
    "vector": Part(vector.measure_vector, vector.show_vector, ("vector",)),
    "rig": Part(rig.measure_rig, rig.show_rig, ("rig",)),
    "ppo": Part(ppo.measure_ppo, ppo.show_ppo, ("ppo",)),
    "agents": Part(acting.measure_agents, acting.show_agents, ("agents", "rti_over_gnmpc_p50")),
    "qp": Part(acting.measure_qp, acting.show_qp, ("qp_solvers",)),
    "cold": Part(cold.measure_cold, cold.show_cold, ("machine_jitter", "cold_start")),
    "training": Part(training.measure_training, training.show_training, ("rl_act", "training")),
    "executors": Part(executors.measure_executors, executors.show_executors, ("executors",)),
    "resets": Part(resets.measure_resets, resets.show_resets, ("resets",)),
    "summary": Part(summary.measure_summary, summary.show_summary, ("summary",)),
    "ppo-curves": Part(ppo.measure_ppo_curves, ppo.show_ppo_curves, ("ppo_curves",)),
}  # in the order they run
PARTS = (
    "envs", "vector", "rig", "ppo", "ppo-curves", "agents", "qp", "cold", "training", "executors", "resets", "summary"
)  # fmt: skip
OPT_IN = ("ppo-curves", "summary")  # parts only --only runs (each about 25 min)


def _add_summary_arguments(parser: argparse.ArgumentParser) -> None:
    """The summary part's sizes."""
    parser.add_argument(
        "--summary-rows",
        type=int,
        default=summary.SUMMARY_ROWS,
        help=f"rows of the summary part's table (default {summary.SUMMARY_ROWS})",
    )
    parser.add_argument(
        "--summary-n",
        nargs="+",
        type=int,
        default=list(summary.SUMMARY_N),
        help=f"values of the bootstrap_ci timings of the mean, median and IQM (default {list(summary.SUMMARY_N)})",
    )
    parser.add_argument(
        "--summary-mean-n",
        nargs="+",
        type=int,
        default=list(summary.SUMMARY_MEAN_N),
        help=f"values of the bootstrap_ci timings of the mean alone (default {list(summary.SUMMARY_MEAN_N)})",
    )
    parser.add_argument(
        "--summary-read-rows",
        nargs="+",
        type=int,
        default=list(summary.SUMMARY_READ_ROWS),
        help=f"rows of the read_rows timings (default {list(summary.SUMMARY_READ_ROWS)})",
    )


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's arguments (``--help``)."""
    parser = argparse.ArgumentParser(
        description="Speed benchmarks: env steps/s (against Gymnasium's Pendulum-v1 in the same run) and agent "
        "act() times; docs/benchmarks.md says what each part measures."
    )
    parser.add_argument("--steps", type=int, default=20000, help="steps per timing (default 20000)")
    parser.add_argument("--repeats", type=int, default=5, help="timings per env; the best is kept (default 5)")
    parser.add_argument("--episodes", type=int, default=3, help="timed episodes per agent and env (default 3)")
    parser.add_argument("--only", nargs="+", choices=PARTS, default=None, help="run these parts only")
    parser.add_argument("--cold-child", default=None, help=argparse.SUPPRESS)  # internal: one cold-start process
    parser.add_argument("--summary-child", default=None, help=argparse.SUPPRESS)  # internal: one summary measurement
    _add_summary_arguments(parser)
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


def main(argv: list[str] | None = None) -> int:
    """Run the chosen parts (every part but ``OPT_IN`` by default), print each, and write the record (``--json``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.cold_child is not None:
        print(json.dumps(cold.cold_child(args.cold_child)))
        return 0
    if args.summary_child is not None:
        print(json.dumps(summary.summary_child(json.loads(args.summary_child))))
        return 0
    if args.steps < 1 or args.repeats < 1 or args.episodes < 1:
        parser.error("--steps, --repeats and --episodes must be >= 1")
    results = provenance(sys.argv[1:] if argv is None else list(argv))
    for name, part in RUNS.items():
        if args.only is None and name not in OPT_IN or args.only is not None and name in args.only:
            results.update(part.measure(args))
            part.show(results)
    if args.json is not None:
        write_results(args.json, results, args.merge)
    return 0

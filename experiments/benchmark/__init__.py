"""Speed and memory benchmarks, each against a reference measured in the same run (``make benchmark``).

    python scripts/benchmark.py [--only PART [PART ...]] [--steps 20000] [--repeats 5] [--json out.json [--merge]]

PART: envs, vector, rig, ppo, ppo-curves, agents, qp, cold, training, executors, resets, summary (all but ppo-curves
and summary by default: each takes about 25 min). One module per part says what it measures (``envs``,
``vector``, ``rig``, ``ppo``, ``acting`` for agents and qp, ``cold``, ``training``, ``executors``, ``resets``,
``summary``); ``record`` writes the JSON record (and merges a partial run into one), ``cli`` runs the parts.
docs/benchmarks.md describes every part and its target.
"""

from experiments.benchmark.cli import OPT_IN, PARTS, RUNS, Part, build_parser, main
from experiments.benchmark.record import ROOT, recorded_argv, write_results

__all__ = ["OPT_IN", "PARTS", "ROOT", "RUNS", "Part", "build_parser", "main", "recorded_argv", "write_results"]

"""Evaluate agents on the nmpc_gym envs (``--help``); with no arguments, the paper-style comparison.

A shim: the code is in ``experiments.cli``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.cli import evaluate_main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(evaluate_main())

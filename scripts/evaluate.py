"""Evaluate agents on the nmpc_gym envs (see ``--help``); with no arguments, the paper-style comparison.

    python scripts/evaluate.py --envs nmpc_gym/VanDerPol-v0 nmpc_gym/TwoLinkArm-v0 --agents nmpc snmpc pid \\
        --references step irregular --seeds 0 1 --workers 2 --out runs/demo
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.cli import evaluate_main  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    return evaluate_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())

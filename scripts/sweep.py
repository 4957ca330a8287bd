"""Run a study: the evaluation matrix crossed with swept variables (see ``--help``).

python scripts/sweep.py --envs nmpc_gym/VanDerPol-v0 --agents nmpc pid sac --sweep mu=0.5:2.0:5 --out runs/mu
python scripts/sweep.py --study studies/results.toml --out runs/results
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.cli import sweep_main  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    return sweep_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())

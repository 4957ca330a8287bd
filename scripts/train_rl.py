"""Train SAC (default), TD3 or PPO on an nmpc_gym env (see ``--help``).

python scripts/train_rl.py --env nmpc_gym/TwoLinkArm-v0 --algo sac --seed 0 --out agents/models
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.cli import train_main  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    return train_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())

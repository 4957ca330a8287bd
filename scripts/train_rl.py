"""Train PPO (default), SAC or TD3 on an nmpc_gym env (``--help``).

A shim: the code is in ``experiments.cli``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.cli import train_main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(train_main())

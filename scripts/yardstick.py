"""Regenerate docs/yardstick.md: the paper's schemes against the full NMPC (``make yardstick``).

A shim: the code is in ``experiments.yardstick``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.yardstick import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

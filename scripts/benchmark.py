"""Speed and memory benchmarks (``make benchmark``; ``--help``).

A shim: the code is in ``experiments.benchmark``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.benchmark import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

"""Regenerate docs/results.md and its figures (``make results``).

A shim: the code is in ``experiments.results``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.results import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

"""Identify a rig's model from an experiment and write it as JSON. A shim: the code is in ``experiments.identify``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.identify import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

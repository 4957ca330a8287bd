"""Regenerate docs/sim_to_real.md: every default agent on the ideal env and on the rig (``make sim-to-real``).

A shim: the code is in ``experiments.sim_to_real``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.sim_to_real import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

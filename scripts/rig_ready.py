"""Regenerate docs/rig_ready.md: the lab workflow on the rig families (``make rig-ready``).

A shim: the code is in ``experiments.rig_ready``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from experiments.rig_ready import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())

"""The documentation site builds with warnings as errors (``make docs``: ``mkdocs build --strict``)."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_docs_site_builds_strictly(tmp_path):
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("the docs extra is not installed (pip install -e '.[docs]')")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "DISABLE_MKDOCS_2_WARNING": "true"}
    out = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    site = tmp_path / "site"
    for page in ("index.html", "envs/index.html", "results/index.html", "reference/nmpc_gym/envs/arm/index.html"):
        assert (site / page).is_file(), page
    # the env pages show the docstrings with the tables generated from the plant records
    arm = (site / "reference/nmpc_gym/envs/arm/index.html").read_text()
    assert "Limit field" in arm and "u_limit2" in arm

"""What a result records about where it came from: package versions and the git commit."""

from __future__ import annotations

import importlib.metadata as md
import platform
import subprocess
from pathlib import Path
from typing import Any

PACKAGES = ("nmpc_gym", "numpy", "scipy", "gymnasium", "pin", "numba", "casadi", "stable-baselines3", "torch")


LOCK = Path(__file__).resolve().parents[2] / "requirements.lock"  # the locked dev/CI environment (make setup)


def versions() -> dict[str, str]:
    """Python, platform, the installed versions of the packages results depend on, and ``environment``:
    whether every package of the lock is installed at its locked version (``lock_status``)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in PACKAGES:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    out["environment"] = lock_status()
    return out


def lock_status(lock: Path = LOCK) -> str:
    """The environment against the lock: "requirements.lock" when every locked package is installed at its
    locked version, else how they differ (at most three named), or "no lock" outside a checkout with one."""
    if not lock.is_file():
        return "no lock"
    differ = []
    for line in lock.read_text().splitlines():
        name, sep, pinned = line.strip().partition("==")
        if line.startswith("#") or not sep:
            continue
        try:
            installed = md.version(name)
        except md.PackageNotFoundError:
            installed = "missing"
        if installed != pinned:
            differ.append(f"{name} {installed} (lock {pinned})")
    if not differ:
        return "requirements.lock"
    return f"not the lock: {len(differ)} package(s) differ, " + ", ".join(differ[:3])


def git_commit() -> dict[str, Any]:
    """The checkout's commit and whether tracked files differ from it (None outside a git checkout)."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root,
                capture_output=True,
                text=True,
                timeout=10,
                check=True,
            ).stdout.strip()
        )
        return {"commit": sha, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}

"""What a result records about where it came from: package versions, the git commit and the code fingerprint.

The fingerprint (``code_fingerprint``) is the sha256 of every source and model file the episodes depend on, per
file and overall; a run directory stores it in run.json, and resuming or reading it back compares it with the
running code (``check_code``), naming the files that differ."""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import platform
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass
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


# -- the code fingerprint ------------------------------------------------------------------------------------------
ROOT = LOCK.parent  # the checkout (or the installed tree) the fingerprinted files are read from
CODE_DIRS = ("nmpc_gym", "agents", "experiments")  # every .py file under them, and model data files (.urdf)
MODEL_DIR = "agents/models"  # every file under it (the trained policies and their metadata), but ...
# ... the training by-products the repository does not keep (.gitignore): checkpoints, evaluation logs, learning
# curves and interrupted models
_BY_PRODUCT_DIRS = ("_ckpt", "_eval")
_BY_PRODUCT_NAMES = ("_curve.png", "_interrupted.")
DATA_SUFFIXES = (".urdf",)
NO_FINGERPRINT = "no code fingerprint: made before run directories recorded one"


def fingerprinted_files(root: Path = ROOT) -> list[Path]:
    """The files whose contents the episodes depend on, sorted: every ``.py`` and ``.urdf`` file under
    ``CODE_DIRS`` and every file under ``MODEL_DIR`` except the training by-products (``__pycache__`` never)."""
    root = Path(root)
    out = set()
    for top in CODE_DIRS:
        for path in (root / top).rglob("*"):
            if path.is_file() and path.suffix in (".py", *DATA_SUFFIXES) and "__pycache__" not in path.parts:
                out.add(path)
    for path in (root / MODEL_DIR).rglob("*"):
        rel = path.relative_to(root / MODEL_DIR)
        if (
            path.is_file()
            and not any(part.endswith(_BY_PRODUCT_DIRS) for part in rel.parts[:-1])
            and not any(s in path.name for s in _BY_PRODUCT_NAMES)
        ):
            out.add(path)
    return sorted(out)


# {file: (size, mtime_ns, sha256)}: a file is hashed again when its size or modification time changes
_HASHES: dict[Path, tuple[int, int, str]] = {}
_SETTLED_S = 2.0  # a file modified less long ago is hashed at every call (a later write may keep its mtime)


def file_sha256(path: Path) -> str:
    """The sha256 of ``path``'s contents (cached by its size and modification time once it is settled)."""
    path = Path(path).resolve()
    st = path.stat()
    cached = _HASHES.get(path)
    if cached is not None and cached[:2] == (st.st_size, st.st_mtime_ns):
        return cached[2]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if time.time_ns() - st.st_mtime_ns > _SETTLED_S * 1e9:
        _HASHES[path] = (st.st_size, st.st_mtime_ns, digest)
    return digest


def code_fingerprint(root: Path = ROOT) -> dict[str, Any]:
    """``{"sha256": overall, "files": {path relative to root: sha256}}`` of ``fingerprinted_files(root)`` as they
    are on disk now; the overall hash is that of the sorted ``path sha256`` lines, so it changes with any file's
    contents, name, addition or removal."""
    root = Path(root)
    files = {path.relative_to(root).as_posix(): file_sha256(path) for path in fingerprinted_files(root)}
    overall = hashlib.sha256("".join(f"{p} {h}\n" for p, h in files.items()).encode()).hexdigest()
    return {"sha256": overall, "files": files}


def current_code() -> dict[str, Any]:
    """The fingerprint of the checkout's code as it is on disk now (``code_fingerprint`` of ``ROOT``): what a run
    directory created or resumed now runs (the workers import and the agents load their files as the episodes
    start)."""
    return code_fingerprint(ROOT)


@dataclass(frozen=True)
class CodeChanges:
    """How a stored fingerprint differs from another (by default the running code's): the files whose contents
    changed, were added or were removed, or that there is no stored fingerprint at all (``unknown``)."""

    changed: tuple[str, ...] = ()
    added: tuple[str, ...] = ()
    removed: tuple[str, ...] = ()
    unknown: bool = False

    def __bool__(self) -> bool:
        return self.unknown or bool(self.changed or self.added or self.removed)

    def describe(self, limit: int = 20) -> str:
        """The differences as one phrase naming the files, at most ``limit`` of each kind (then how many more: the
        fields hold them all); "" when there are none."""
        if self.unknown:
            return NO_FINGERPRINT
        parts = []
        for what, files in (("changed", self.changed), ("added", self.added), ("removed", self.removed)):
            if files:
                more = f" and {len(files) - limit} more" if len(files) > limit else ""
                parts.append(f"{what} {', '.join(files[:limit])}{more}")
        return "; ".join(parts)

    def to_json(self) -> dict[str, Any]:
        return {
            "changed": list(self.changed),
            "added": list(self.added),
            "removed": list(self.removed),
            "unknown": self.unknown,
        }


def code_changes(stored: Any, current: Mapping[str, Any] | None = None) -> CodeChanges:
    """How the fingerprint ``stored`` (run.json's ``code``; None or malformed: ``unknown``) differs from
    ``current`` (default: the running code's, ``current_code``)."""
    current = current_code() if current is None else current
    if not isinstance(stored, Mapping) or not isinstance(stored.get("files"), Mapping):
        return CodeChanges(unknown=True)
    old, new = dict(stored["files"]), dict(current["files"])
    if stored.get("sha256") == current.get("sha256") and old == new:
        return CodeChanges()
    return CodeChanges(
        changed=tuple(sorted(p for p in old.keys() & new.keys() if old[p] != new[p])),
        added=tuple(sorted(new.keys() - old.keys())),
        removed=tuple(sorted(old.keys() - new.keys())),
    )


class ChangedCodeError(RuntimeError):
    """A stored run was made by other code than the running code's (and that was not accepted)."""


def check_code(where: str, stored: Any, accept_changed_code: bool = False) -> CodeChanges:
    """The differences between the fingerprint ``stored`` of the run at ``where`` and the running code.

    Raises:
        ChangedCodeError: they differ (or ``stored`` is missing) and ``accept_changed_code`` is False; the
            message names the files.
    """
    changes = code_changes(stored)
    if changes and not accept_changed_code:
        raise ChangedCodeError(
            f"{where} was made by other code than this checkout's ({changes.describe()}): its episodes would mix "
            "with episodes of this code; re-run it (remove it, or choose another output directory), or accept "
            "its episodes as they are with --accept-changed-code (accept_changed_code=True), and the page "
            "lists these files"
        )
    return changes

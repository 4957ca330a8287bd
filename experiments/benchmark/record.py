"""The benchmark's JSON record: its provenance, the command line as recorded, and a partial run merged in."""

from __future__ import annotations

import json
import platform
from pathlib import Path

from nmpc_gym.evaluation.provenance import git_commit, versions

ROOT = Path(__file__).resolve().parents[2]  # the checkout
PROVENANCE = ("versions", "git", "machine", "argv")


def provenance(argv: list[str]) -> dict:
    """The record's header: package versions, the commit, the machine and the command line (``recorded_argv``)."""
    return {"versions": versions(), "git": git_commit(), "machine": platform.platform(), "argv": recorded_argv(argv)}


def recorded_argv(argv: list[str]) -> list[str]:
    """The command line as the JSON records it: a path relative to the checkout, or its file name if it lies
    outside (a temporary file), never a machine path."""
    out = []
    for a in argv:
        p = Path(a)
        if p.is_absolute():
            a = str(p.resolve().relative_to(ROOT)) if p.resolve().is_relative_to(ROOT) else p.name
        out.append(a)
    return out


def write_results(path: Path, results: dict, merge: bool) -> None:
    """Write ``results`` to ``path``; with ``merge``, into the file's record (its other parts kept)."""
    if merge and path.is_file():
        run = {k: results.pop(k) for k in PROVENANCE}
        merged = json.loads(path.read_text())
        # an earlier merged run whose parts this one replaces all describes nothing left in the file
        earlier = [m for m in merged.get("merged", []) if not set(m.get("parts", ())) <= set(results)]
        merged["merged"] = [*earlier, {**run, "parts": sorted(results)}]
        results = {**merged, **results}
    path.write_text(json.dumps(results, indent=2))

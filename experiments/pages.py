"""What the generated pages share: their command line, the smoke-run switch and the provenance they print.

``make results`` and ``make yardstick`` take the same options (workers, executor, run directories, where the
page goes, ``--smoke``, ``--accept-changed-code``); a smoke run writes its page beside its run directories, never
into ``docs/``. A page shows paths relative to the checkout (``shown_path``) and lists the run directories that
other code made (``code_note``).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import agents
from nmpc_gym.evaluation.executors import make_executor
from nmpc_gym.evaluation.provenance import versions
from nmpc_gym.evaluation.run_directory import check_run_code
from nmpc_gym.evaluation.runner import evaluate
from nmpc_gym.evaluation.spec import EvalConfig

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class PageRun:
    """How one page is produced.

    Attributes:
        workers: worker processes of the executor.
        executor: "local" or "ray".
        runs: the run directories' parent.
        docs: where the page and its figures go.
        smoke: a pipeline check (one seed, 1 s episodes); the page says so.
        rerun: agents whose finished episodes are dropped from the run directories first, so that they run
            again (after their models were retrained: ``run_directory.forget``).
        accept_changed_code: resume run directories made by other code than the running code's (their run.json
            fingerprints differ, or they have none) instead of refusing them; the page lists them (``code_note``).
    """

    workers: int
    executor: str
    runs: Path
    docs: Path
    smoke: bool
    rerun: tuple[str, ...] = ()
    accept_changed_code: bool = False

    def forget_reruns(self) -> int:
        """Drop the ``rerun`` agents' episodes from every run directory under ``runs``; returns how many."""
        from nmpc_gym.evaluation.run_directory import forget

        if not self.rerun or not self.runs.is_dir():
            return 0
        return sum(forget(csv.parent, set(self.rerun)) for csv in sorted(self.runs.rglob("metrics.csv")))

    @property
    def command(self) -> str:
        """The options as the page quotes them."""
        accept = " --accept-changed-code" if self.accept_changed_code else ""
        return f"--workers {self.workers} --executor {self.executor}{accept}"


def parse_page_run(argv: list[str] | None, description: str, name: str, smoke_help: str) -> PageRun:
    """The page command line: run directories default to runs/<name> (runs/<name>_smoke with --smoke), the page
    to docs/ (the smoke run's to runs/<name>_smoke/docs)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--executor", default="local", choices=("local", "ray"))
    p.add_argument(
        "--runs", type=Path, default=None, help=f"run directories (default runs/{name}, runs/{name}_smoke with --smoke)"
    )
    p.add_argument(
        "--docs",
        type=Path,
        default=None,
        help=f"where the page goes (default docs, runs/{name}_smoke/docs with --smoke)",
    )
    p.add_argument("--smoke", action="store_true", help=smoke_help)
    p.add_argument(
        "--rerun",
        nargs="+",
        default=[],
        metavar="AGENT",
        help="run these agents' episodes again (their finished ones are dropped first), e.g. after retraining models",
    )
    add_accept_argument(p)
    args = p.parse_args(argv)
    smoke_dir = ROOT / "runs" / f"{name}_smoke"
    return PageRun(
        workers=args.workers,
        executor=args.executor,
        runs=args.runs or (smoke_dir if args.smoke else ROOT / "runs" / name),
        docs=args.docs or (smoke_dir / "docs" if args.smoke else ROOT / "docs"),
        smoke=args.smoke,
        rerun=tuple(args.rerun),
        accept_changed_code=args.accept_changed_code,
    )


def add_accept_argument(p: argparse.ArgumentParser) -> None:
    """``--accept-changed-code``: resume run directories that other code made (the page then lists them)."""
    p.add_argument(
        "--accept-changed-code",
        action="store_true",
        help="resume run directories made by other code than this checkout's (their run.json code fingerprint "
        "differs, or they have none) instead of refusing them; the page lists the differing files",
    )


def shown_path(path: Path) -> str:
    """``path`` as a page shows it: relative to the checkout, or by its name alone when it is outside (a page never
    shows a machine's absolute path)."""
    full = Path(path).resolve()
    return full.relative_to(ROOT).as_posix() if full.is_relative_to(ROOT) else full.name


def code_note(runs: Path | list[Path]) -> str:
    """A page's sentence on the run directories under ``runs`` (each directory holding a run.json, or a list of
    them) that other code than the running code made, naming the files that differ per directory; "" when the
    running code made them all. Only run directories accepted with ``--accept-changed-code`` get this far (the
    others are refused)."""
    dirs = sorted({p.parent for p in Path(runs).rglob("run.json")}) if isinstance(runs, Path) else sorted(runs)
    by_change: dict[str, list[str]] = {}  # the directories whose differences read the same, together
    for d in dirs:
        changes = check_run_code(d, accept_changed_code=True)
        if changes:
            by_change.setdefault(changes.describe(), []).append(f"`{shown_path(d)}`")
    if not by_change:
        return ""
    parts = [f"{', '.join(names)} ({what})" for what, names in by_change.items()]
    return (
        f"Run directories made by other code than this page's, their episodes accepted as they are "
        f"(`--accept-changed-code`): {'; '.join(parts)}."
    )


def commit_label(git: dict) -> str:
    """A commit as the pages show it: 10 hex digits, and whether tracked files differed from it."""
    return f"{str(git.get('commit'))[:10]}" + (" + uncommitted changes" if git.get("dirty") else "")


def made_at(run: Path) -> str:
    """The commit a run directory was created at, as the pages show it."""
    return commit_label(json.loads((run / "run.json").read_text()).get("git") or {})


def versions_text() -> str:
    """The versions results depend on, as one comma-separated list."""
    return ", ".join(f"{k} {v}" for k, v in versions().items() if v)


class PartRuns:
    """A page's parts, each a run directory under ``page.runs`` evaluated (or resumed) on one executor: ``rows`` by
    part name, how many episodes were resumed and the wall time since construction."""

    def __init__(self, page: PageRun) -> None:
        page.runs.mkdir(parents=True, exist_ok=True)
        if page.rerun:
            print(f"--rerun {' '.join(page.rerun)}: {page.forget_reruns()} episodes dropped", flush=True)
        self.page = page
        self.executor = make_executor(page.executor, page.workers)
        self.rows: dict[str, list[Any]] = {}
        self.n_resumed = 0
        self._t0 = time.perf_counter()

    def evaluate(self, configs: dict[str, EvalConfig], what: str = "") -> None:
        """Run (or resume) each part of ``configs`` into ``page.runs / name``."""
        for name, config in configs.items():
            print(f"{name}: {len(config.jobs())} episodes{what}", flush=True)
            self.rows[name] = evaluate(
                config,
                self.page.runs / name,
                agents.make,
                executor=self.executor,
                progress=self._progress,
                accept_changed_code=self.page.accept_changed_code,
            )

    def _progress(self, row: dict) -> None:
        if row.get("skipped"):
            self.n_resumed += 1

    @property
    def wall_s(self) -> float:
        return time.perf_counter() - self._t0

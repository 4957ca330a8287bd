"""Run directories: the files of one evaluation, safe to resume and guarded against concurrent use.

A run directory holds ``run.json`` (configuration, versions, git commit, code fingerprint), ``metrics.csv`` (one row per
finished episode, appended and flushed as each finishes), ``episodes/*.npz`` (the Episode data, written
atomically before its row), ``failures/*.txt`` (the traceback of each failed episode) and ``.lock``.

- Rerunning the same configuration on the same directory skips finished episodes; an episode file
  without its row (an interrupted write) is recovered from the file by the runner.
- One process at a time: ``open`` takes an exclusive lock (``RunLock``) and a second process refuses at
  once, naming the holder's pid and host. The operating system releases the lock when its holder dies,
  so the lock of a crashed or killed run is taken over (with a ``StaleLockWarning`` naming it).
- Reopening refuses rows that do not belong to the configuration or repeat an episode: a summary is never
  built from them.
- Reopening refuses a directory made by other code (its run.json code fingerprint differs from the running
  code's, ``provenance.check_code``, or it has none), naming the files, unless ``accept_changed_code``; the
  acceptance is recorded in run.json (``accepted_code``).
- metrics.csv's first column is ``variant`` (the variant's name); directories written when it was called
  ``agent`` are read through ``upgrade_header`` (and their header is rewritten when they are resumed).
"""

from __future__ import annotations

import csv
import json
import os
import socket
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, UTC
from pathlib import Path
from typing import Any

from nmpc_gym.evaluation.episode import Episode
from nmpc_gym.evaluation.metrics import PER_INPUT, PER_OUTPUT
from nmpc_gym.evaluation import provenance
from nmpc_gym.evaluation.provenance import ChangedCodeError, CodeChanges, git_commit, versions
from nmpc_gym.evaluation.scenario import is_callable_reference, tracking_env
from nmpc_gym.evaluation.spec import EvalConfig, Variant, latency_conditions

ID_COLUMNS = ("variant", "env", "reference", "seed", "spec", "failed", "error")
# the identity columns of run directories written before the first was named for what it holds (the variant's name)
OLD_ID_COLUMNS = ("agent",) + ID_COLUMNS[1:]
# a metrics.csv row: every cell a string as stored, except ``failed``, a bool before storage and after
# (``RunDirectory``, ``report.read_rows``)
Row = dict[str, Any]
SCALAR_COLUMNS = (
    "nrmse_worst",
    "rmse_worst",
    "return",
    "steps",
    "fallbacks",
    "diverged",
    "ct_p50_ms",
    "ct_p95_ms",
    "ct_max_ms",
    "deadline_misses",
)
LOCK_NAME = ".lock"
# files a directory may hold before its run.json: a sweep writes its study file first
_BEFORE_RUN = ("episodes", "study.toml", LOCK_NAME)


def columns(ny: int, nu: int) -> tuple[str, ...]:
    """metrics.csv columns for plants with up to ny outputs and nu inputs (per-signal metrics suffixed _i)."""
    return (
        ID_COLUMNS
        + tuple(f"{m}_{i}" for m in PER_OUTPUT for i in range(ny))
        + tuple(f"{m}_{i}" for m in PER_INPUT for i in range(nu))
        + SCALAR_COLUMNS
    )


def config_columns(config: EvalConfig) -> tuple[str, ...]:
    """metrics.csv columns for the plants of ``config``."""
    plants = [tracking_env(env_id).plant for env_id in config.envs]
    return columns(max(p.ny for p in plants), max(p.nu for p in plants))


def upgrade_header(fieldnames: Any) -> tuple[str, ...]:
    """metrics.csv's header in today's names: a header of an earlier version (``OLD_ID_COLUMNS`` first) with its
    first column renamed ``variant``; any other header unchanged."""
    names = tuple(fieldnames or ())
    if names[: len(OLD_ID_COLUMNS)] == OLD_ID_COLUMNS:
        return ID_COLUMNS + names[len(OLD_ID_COLUMNS) :]
    return names


def check_run_code(path: Path, accept_changed_code: bool = False) -> CodeChanges:
    """How the code that made the run directory at ``path`` differs from the running code (its run.json's
    fingerprint against ``provenance.current_code``), for readers of a stored run.

    Raises:
        RunDirectoryError: they differ (or run.json has no fingerprint) and ``accept_changed_code`` is False;
            the message names the files; or run.json is missing or corrupted.
    """
    meta_path = Path(path) / "run.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise RunDirectoryError(f"{meta_path} is missing or corrupted ({exc})") from None
    try:
        return provenance.check_code(repr(str(path)), meta.get("code"), accept_changed_code)
    except ChangedCodeError as exc:
        raise RunDirectoryError(str(exc)) from None


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def episode_key(env_id: str, reference: str, seed: int, variant: Variant) -> str:
    """The episode's file name stem (and its identity in a run directory)."""
    ref = _safe(reference) if is_callable_reference(reference) else reference
    return f"{env_id.split('/')[-1]}__{ref}__s{seed}__{_safe(variant.name)}"


def job_row(job: tuple[str, str, int, Variant]) -> dict[str, Any]:
    """The identity columns of an episode's metrics.csv row."""
    env_id, reference, seed, variant = job
    return {
        "variant": variant.name,
        "env": env_id,
        "reference": reference,
        "seed": seed,
        "spec": variant.to_json(),
        "failed": False,
        "error": "",
    }


def parse_failed(cell: Any, where: str) -> bool:
    """A stored ``failed`` cell ("True" / "False", or already a bool) as a bool.

    Raises:
        RunDirectoryError: any other value (``where`` names the file and line).
    """
    if isinstance(cell, bool):
        return cell
    if cell not in ("True", "False"):
        raise RunDirectoryError(f"{where}: the failed cell must be 'True' or 'False', got {cell!r}")
    return cell == "True"


def row_key(row: Mapping[str, Any]) -> str:
    """The episode key of a metrics.csv row."""
    return episode_key(row["env"], row["reference"], int(row["seed"]), Variant.from_json(row["spec"]))


class RunDirectoryError(RuntimeError):
    """The output directory cannot be used (corrupted, another configuration, unwritable, in use)."""


class StaleLockWarning(UserWarning):
    """A run directory's lock was left by a process that is no longer running and has been taken over."""


class RunLock:
    """An exclusive, advisory lock on a run directory (``flock`` on its ``.lock`` file, POSIX).

    The file names the holder (pid, host, start time) for the refusal message; the lock itself is the
    kernel's, so it ends with its holder however that ends, and a file still naming a holder when the lock
    is free was left by a process that died: it is taken over with a ``StaleLockWarning``.
    """

    def __init__(self, directory: Path) -> None:
        import fcntl

        self._fcntl = fcntl
        self.path = Path(directory) / LOCK_NAME
        self._fd: int | None = None

    @staticmethod
    def holder_text(info: dict[str, Any]) -> str:
        return f"pid {info.get('pid')} on host {info.get('host')} (since {info.get('started')})"

    def _read(self, fd: int) -> dict[str, Any]:
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, 4096)
        try:
            return json.loads(data) if data.strip() else {}
        except ValueError:
            return {"pid": "?", "host": "?", "started": "?"}

    def _try(self, fd: int) -> bool:
        try:
            self._fcntl.flock(fd, self._fcntl.LOCK_EX | self._fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def check_free(self) -> None:
        """Raise ``RunDirectoryError`` naming the holder if another process holds the lock (changes nothing)."""
        if self._fd is not None or not self.path.is_file():
            return
        fd = os.open(self.path, os.O_RDONLY)
        try:
            if not self._try(fd):
                raise RunDirectoryError(self._busy(self._read(fd)))
            self._fcntl.flock(fd, self._fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def _busy(self, info: dict[str, Any]) -> str:
        return (
            f"{str(self.path.parent)!r} is in use by another run: {self.holder_text(info)}; nothing was changed. "
            "Wait for it to finish, or choose another --out"
        )

    def acquire(self) -> None:
        """Take the lock or raise ``RunDirectoryError`` naming its holder."""
        if self._fd is not None:
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        if not self._try(fd):
            info = self._read(fd)
            os.close(fd)
            raise RunDirectoryError(self._busy(info))
        stale = self._read(fd)
        if stale:
            warnings.warn(
                f"{str(self.path.parent)!r}: taking over the lock of {self.holder_text(stale)}, which is no longer "
                "running (it ended without releasing it); episodes it finished are kept",
                StaleLockWarning,
                stacklevel=3,
            )
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(me).encode())
        os.fsync(fd)
        self._fd = fd

    def release(self) -> None:
        """Empty the file (a clean end leaves no holder named) and release the lock."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        os.ftruncate(fd, 0)
        self._fcntl.flock(fd, self._fcntl.LOCK_UN)
        os.close(fd)


@dataclass
class RunDirectory:
    """The files of one run; ``open`` creates it or checks it for a resume, holding its lock until ``close``.

    ``done`` holds the finished (not failed) episodes by key. Failed episodes are not done: opening a
    run again drops their rows (metrics.csv is rewritten atomically) so that the rerun retries them.
    Use it as a context manager (or call ``close``) to release the lock.
    """

    path: Path
    columns: tuple[str, ...]
    keys: frozenset[str] = frozenset()
    done: dict[str, Row] = field(default_factory=dict)
    failed: dict[str, Row] = field(default_factory=dict)  # failed in this session
    lock: RunLock | None = None
    # how the code that made the directory differs from the running code (accepted: ``open``)
    code_changes: CodeChanges = CodeChanges()

    @property
    def csv_path(self) -> Path:
        return self.path / "metrics.csv"

    @property
    def episodes(self) -> Path:
        return self.path / "episodes"

    @property
    def failures(self) -> Path:
        return self.path / "failures"

    def __enter__(self) -> RunDirectory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the lock."""
        if self.lock is not None:
            self.lock.release()

    @staticmethod
    def check_free(path: Path) -> None:
        """Raise ``RunDirectoryError`` at once if another process holds ``path``'s lock (changes nothing)."""
        if Path(path).is_dir():
            RunLock(Path(path)).check_free()

    @classmethod
    def open(cls, path: Path, config: EvalConfig, *, accept_changed_code: bool = False) -> RunDirectory:
        """Create the run directory of ``config`` at ``path`` or reopen it to resume, and lock it.

        Args:
            accept_changed_code: resume a directory made by other code than the running code's (its fingerprint
                differs, or it has none): its episodes are kept, ``code_changes`` names the files and run.json
                records the acceptance (``accepted_code``). Without it such a directory is refused.

        Raises:
            RunDirectoryError: in use by another process, not a run directory, unwritable, corrupted, holding
                another configuration, made by other code (and ``accept_changed_code`` is False), or holding rows
                that repeat an episode or belong to no episode of ``config``. Nothing is changed then (except an
                empty ``.lock`` file when the lock was free).
        """
        path = Path(path)
        meta_path = path / "run.json"
        if path.is_dir() and not meta_path.exists():
            episodes = path / "episodes"
            existing = [p.name for p in path.iterdir() if p.name not in _BEFORE_RUN]
            existing += [p.name for p in episodes.iterdir()] if episodes.is_dir() else []
            if existing:
                raise RunDirectoryError(
                    f"{str(path)!r} is not empty but has no run.json: it is not a run directory "
                    "of this tool (or a corrupted one); choose another --out"
                )
        try:
            path.mkdir(parents=True, exist_ok=True)
            lock = RunLock(path)
            lock.acquire()
        except OSError as exc:
            raise RunDirectoryError(f"cannot write to the output directory {str(path)!r}: {exc}") from None
        rd = cls(path, config_columns(config), frozenset(episode_key(*job) for job in config.jobs()), lock=lock)
        try:
            rd._open(config, meta_path, accept_changed_code)
        except BaseException:
            lock.release()
            raise
        return rd

    def _open(self, config: EvalConfig, meta_path: Path, accept_changed_code: bool) -> None:
        try:
            self.episodes.mkdir(exist_ok=True)
        except OSError as exc:
            raise RunDirectoryError(f"cannot write to the output directory {str(self.path)!r}: {exc}") from None
        if not meta_path.exists():
            meta = {
                "config": config.to_dict(),
                "versions": versions(),
                "git": git_commit(),
                "code": provenance.current_code(),
                # with the measured latency the applied inputs depend on this machine's act() times
                "bit_reproducible": not any(latency_conditions(s, config)[1] for s in config.variants),
                "created": datetime.now(UTC).isoformat(timespec="seconds"),
            }
            meta_path.write_text(json.dumps(meta, indent=2))
            with open(self.csv_path, "w", newline="") as fh:
                csv.writer(fh).writerow(self.columns)
            return
        try:
            meta = json.loads(meta_path.read_text())
            stored = EvalConfig.from_dict(meta["config"]).to_dict()  # the forms of earlier versions read too
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise RunDirectoryError(
                f"{meta_path} is corrupted ({exc}); nothing was changed; choose another --out"
            ) from None
        current = config.to_dict()
        if stored != current:
            diff = sorted(k for k in stored.keys() | current.keys() if stored.get(k) != current.get(k))
            raise RunDirectoryError(
                f"{str(self.path)!r} holds a run with another configuration (differs in {diff}); "
                "rerun the same command to resume it, or choose another --out"
            )
        try:
            self.code_changes = provenance.check_code(repr(str(self.path)), meta.get("code"), accept_changed_code)
        except ChangedCodeError as exc:
            raise RunDirectoryError(f"{exc}; nothing was changed") from None
        self._read_rows()
        if self.code_changes:  # accepted: the directory now holds episodes of both codes
            accepted = {
                "at": datetime.now(UTC).isoformat(timespec="seconds"),
                "sha256": provenance.current_code()["sha256"],
                **self.code_changes.to_json(),
            }
            meta["accepted_code"] = [*meta.get("accepted_code", []), accepted]
            tmp = meta_path.with_name("run.json.tmp")
            tmp.write_text(json.dumps(meta, indent=2))
            os.replace(tmp, meta_path)

    def _read_rows(self) -> None:
        try:
            text = self.csv_path.read_text()
        except OSError as exc:
            raise RunDirectoryError(f"{self.csv_path} is missing or unreadable ({exc}); nothing was changed") from None
        if text and not text.endswith("\n"):
            raise RunDirectoryError(
                f"{self.csv_path} ends in a partial line (an interrupted write?); "
                "remove that last line to resume; nothing was changed"
            )
        reader = csv.DictReader(text.splitlines())
        stored_header = tuple(reader.fieldnames or ())
        reader.fieldnames = list(upgrade_header(stored_header))
        if tuple(reader.fieldnames) != self.columns:
            raise RunDirectoryError(
                f"{self.csv_path} has unexpected columns; it was written by another version or edited; "
                "nothing was changed"
            )
        failed = 0
        seen: dict[str, int] = {}
        for n, row in enumerate(reader, start=2):
            if None in row or any(row[c] is None for c in self.columns):
                raise RunDirectoryError(f"{self.csv_path} line {n} is malformed; nothing was changed")
            key = row_key(row)
            if key not in self.keys:
                raise RunDirectoryError(
                    f"{self.csv_path} line {n} is an episode ({key}) that is not in this run's configuration "
                    "(edited, or copied from another run?); nothing was changed"
                )
            if key in seen:
                raise RunDirectoryError(
                    f"{self.csv_path} line {n} repeats the episode {key} of line {seen[key]} (two runs wrote to "
                    "this directory at once?); nothing was changed; remove the repeated rows, or choose another "
                    "--out"
                )
            seen[key] = n
            row["failed"] = parse_failed(row["failed"], f"{self.csv_path} line {n}")
            if row["failed"]:
                failed += 1
                continue
            if not (self.episodes / f"{key}.npz").is_file():
                raise RunDirectoryError(
                    f"{self.csv_path} line {n} refers to a missing episode file {key}.npz; nothing was changed"
                )
            self.done[key] = row
        if failed or stored_header != self.columns:  # forget failed episodes so that they run again; today's header
            tmp = self.csv_path.with_name("metrics.csv.tmp")
            with open(tmp, "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=self.columns)
                writer.writeheader()
                writer.writerows(self.done.values())
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.csv_path)

    def write(self, key: str, row: Row, ep: Episode | None) -> None:
        """Episode file first (atomic), then its row, flushed to disk; a failure's traceback to failures/."""
        row = dict(row)
        trace = row.pop("trace", None)
        unknown = sorted(set(row) - set(self.columns))
        if unknown:
            raise RunDirectoryError(f"row for {key} has values for columns this run does not have: {unknown}")
        failed = row.get("failed", False)
        if not isinstance(failed, bool):
            raise RunDirectoryError(f"row for {key}: failed must be a bool, got {failed!r}")
        if ep is not None:
            ep.save(self.episodes / f"{key}.npz")
        if trace:
            self.failures.mkdir(exist_ok=True)
            (self.failures / f"{key}.txt").write_text(trace)
        with open(self.csv_path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=self.columns).writerow(row)
            fh.flush()
            os.fsync(fh.fileno())
        stored: Row = {k: str(row.get(k, "")) for k in self.columns}
        stored["failed"] = failed  # a bool, as the rows read back (``_read_rows``)
        (self.failed if failed else self.done)[key] = stored


def forget(path: Path, agents: set[str] | frozenset[str] | tuple[str, ...]) -> int:
    """Drop the finished episodes of ``agents`` (a variant's agent, whatever its options and conditions) from the
    run directory at ``path``, so that the next run of its configuration repeats them: after the agents' models
    were retrained, say. Under the run's lock: the rows leave metrics.csv (rewritten atomically) and their
    episode files are deleted. Returns how many episodes were dropped (0 where ``path`` holds no metrics.csv).

    Raises:
        RunDirectoryError: another process holds the run, or metrics.csv is unreadable.
    """
    path, names = Path(path), set(agents)
    csv_path = path / "metrics.csv"
    if not csv_path.is_file() or not names:
        return 0
    lock = RunLock(path)
    lock.acquire()
    try:
        reader = csv.DictReader(csv_path.read_text().splitlines())
        keep: list[dict[str, str]] = []
        drop: list[dict[str, str]] = []
        for row in reader:
            (drop if Variant.from_json(row["spec"]).agent in names else keep).append(row)
        if drop:
            tmp = csv_path.with_name("metrics.csv.tmp")
            with open(tmp, "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=list(reader.fieldnames or ()))
                writer.writeheader()
                writer.writerows(keep)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, csv_path)
            for row in drop:
                (path / "episodes" / f"{row_key(row)}.npz").unlink(missing_ok=True)
    finally:
        lock.release()
    return len(drop)

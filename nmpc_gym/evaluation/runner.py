"""evaluate(): the env x reference x seed x agent-spec matrix, in parallel, resumable, on disk.

A run directory holds ``run.json`` (configuration, versions, git commit), ``metrics.csv`` (one row
per finished episode, appended and flushed as each finishes), ``episodes/*.npz`` (the Episode data,
written atomically before its row). Rerunning the same configuration on the same directory skips
finished episodes; an episode file without its row (an interrupted write) is recovered from the file.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import platform
import subprocess
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from multiprocessing import get_all_start_methods, get_context
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.evaluation.episode import Episode, rollout
from nmpc_gym.evaluation.metrics import PER_INPUT, PER_OUTPUT, episode_metrics

# The model parameter that "mismatch" scales, per plant (reconstruction section 7.1)
MISMATCH_FIELDS = {"PendulumParams": "m", "VanDerPolParams": "mu", "ArmParams": "m2"}
ID_COLUMNS = ("agent", "env", "reference", "seed", "spec", "failed", "error")
METRIC_COLUMNS = tuple(f"{m}_{i}" for m in PER_OUTPUT for i in range(2)) + tuple(
    f"{m}_{i}" for m in PER_INPUT for i in range(2)) + (
    "nrmse_worst", "rmse_worst", "return", "steps", "fallbacks", "diverged", "ct_p50_ms", "ct_p95_ms",
    "ct_max_ms", "deadline_misses")
COLUMNS = ID_COLUMNS + METRIC_COLUMNS

AgentFactory = Callable[..., Any]  # (name, env, model_params=..., **options) -> Agent


class RunDirectoryError(RuntimeError):
    """The output directory cannot be used (corrupted, another configuration, unwritable)."""


@dataclass(frozen=True)
class AgentSpec:
    """An agent and the conditions it is evaluated under.

    Attributes:
        agent: agent name for the factory (e.g. "nmpc").
        options: agent options as (key, value) pairs.
        mismatch: factor on the plant's mismatch parameter (pendulum m, Van der Pol mu, arm m2) in the
            agent's prediction model; 1.0 is a perfect model.
        input_disturbance: constant input disturbance added to the plant input (env units).
        measurement_noise: std of the noise on the observed state.
        label: display name; default derived from the fields.
    """

    agent: str
    options: tuple[tuple[str, Any], ...] = ()
    mismatch: float = 1.0
    input_disturbance: float = 0.0
    measurement_noise: float = 0.0
    label: str | None = None

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        parts = [self.agent] + [f"{k}={v}" for k, v in self.options]
        if self.mismatch != 1.0:
            parts.append(f"model x{self.mismatch:g}")
        if self.input_disturbance:
            parts.append(f"dist {self.input_disturbance:g}")
        if self.measurement_noise:
            parts.append(f"noise {self.measurement_noise:g}")
        return " ".join(parts)


@dataclass(frozen=True)
class EvalConfig:
    """The evaluation matrix. ``duration`` None keeps each env's default episode length."""

    envs: tuple[str, ...]
    references: tuple[str, ...]
    seeds: tuple[int, ...]
    agents: tuple[AgentSpec, ...]
    duration: float | None = None

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["agents"] = [dict(dataclasses.asdict(a), options=[list(o) for o in a.options]) for a in self.agents]
        return json.loads(json.dumps(d))

    def jobs(self) -> list[tuple[str, str, int, AgentSpec]]:
        return [(e, r, s, a) for e in self.envs for r in self.references for s in self.seeds for a in self.agents]


def episode_key(env_id: str, reference: str, seed: int, spec: AgentSpec) -> str:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in spec.name)
    return f"{env_id.split('/')[-1]}__{reference}__s{seed}__{safe}"


def validate(config: EvalConfig, agent_factory: AgentFactory) -> None:
    """Fail before anything runs: unknown envs, references, agents or options raise ValueError."""
    for env_id in config.envs:
        if env_id not in nmpc_gym.ENV_IDS:
            raise ValueError(f"unknown env {env_id!r}; valid: {list(nmpc_gym.ENV_IDS)}")
    if not config.seeds or not config.agents or not config.references:
        raise ValueError("envs, references, seeds and agents must each list at least one value")
    if len({a.name for a in config.agents}) != len(config.agents):
        raise ValueError(f"agent specs must have distinct names, got {[a.name for a in config.agents]}")
    for env_id in config.envs:
        env = make_env(env_id, "step", AgentSpec("zero"), config.duration)
        valid = list(env.unwrapped.reference_names)
        for ref in config.references:
            if ref not in valid:
                raise ValueError(f"unknown reference {ref!r} for {env_id}; valid: {valid}")
        for spec in config.agents:
            if not np.isfinite(spec.mismatch) or spec.mismatch <= 0:
                raise ValueError(f"mismatch must be a number > 0, got {spec.mismatch!r}")
            make_env(env_id, "step", spec, config.duration)  # validates disturbance and noise
            agent_factory(spec.agent, env, model_params=model_params(env, spec), **dict(spec.options))


def make_env(env_id: str, reference: str, spec: AgentSpec, duration: float | None) -> gym.Env:
    kwargs: dict[str, Any] = {"reference": reference, "input_disturbance": spec.input_disturbance,
                              "measurement_noise": spec.measurement_noise}
    if duration is not None:
        kwargs["duration"] = duration
    return gym.make(env_id, **kwargs)


def model_params(env: gym.Env, spec: AgentSpec) -> Any:
    if spec.mismatch == 1.0:
        return None
    p = env.unwrapped.params
    f = MISMATCH_FIELDS[type(p).__name__]
    return dataclasses.replace(p, **{f: spec.mismatch * getattr(p, f)})


def run_job(job: tuple[str, str, int, AgentSpec], duration: float | None,
            agent_factory: AgentFactory) -> tuple[dict[str, Any], Episode | None]:
    """One episode -> (metrics row, Episode); an exception gives a failed row and no Episode."""
    env_id, reference, seed, spec = job
    row: dict[str, Any] = {"agent": spec.name, "env": env_id, "reference": reference, "seed": seed,
                           "spec": json.dumps(dataclasses.asdict(spec), default=list), "failed": False, "error": ""}
    try:
        env = make_env(env_id, reference, spec, duration)
        agent = agent_factory(spec.agent, env, model_params=model_params(env, spec), **dict(spec.options))
        agent.act(env.reset(seed=seed)[0])  # JIT/cache warm-up, kept out of the timings (rollout resets both)
        ep = rollout(env, agent, seed)
        row.update(episode_metrics(ep, step=reference == "step"))
        return row, ep
    except Exception as exc:  # one failing episode must not stop the others
        row.update(failed=True, error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500])
        row["trace"] = traceback.format_exc()
        return row, None


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("nmpc_gym", "numpy", "scipy", "gymnasium", "pin", "numba", "stable-baselines3", "torch"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def git_commit() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10,
                             check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                    capture_output=True, text=True, timeout=10, check=True).stdout.strip())
        return {"commit": sha, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


@dataclass
class RunDirectory:
    """The files of one run; ``open`` creates it or checks it for a resume."""

    path: Path
    done: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def csv_path(self) -> Path:
        return self.path / "metrics.csv"

    @property
    def episodes(self) -> Path:
        return self.path / "episodes"

    @classmethod
    def open(cls, path: Path, config: EvalConfig) -> RunDirectory:
        path = Path(path)
        rd = cls(path)
        meta_path = path / "run.json"
        try:
            path.mkdir(parents=True, exist_ok=True)
            rd.episodes.mkdir(exist_ok=True)
            probe = path / ".write_test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise RunDirectoryError(f"cannot write to the output directory {str(path)!r}: {exc}") from None
        existing = [p.name for p in path.iterdir() if p.name != "episodes"] + [p.name for p in rd.episodes.iterdir()]
        if not meta_path.exists():
            if existing:
                raise RunDirectoryError(f"{str(path)!r} is not empty but has no run.json: it is not a run directory "
                                        "of this tool (or a corrupted one); choose another --out")
            meta = {"config": config.to_json(), "versions": versions(), "git": git_commit(),
                    "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}
            meta_path.write_text(json.dumps(meta, indent=2))
            with open(rd.csv_path, "w", newline="") as fh:
                csv.writer(fh).writerow(COLUMNS)
            return rd
        try:
            meta = json.loads(meta_path.read_text())
            stored = meta["config"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise RunDirectoryError(f"{meta_path} is corrupted ({exc}); nothing was changed; choose another --out") \
                from None
        if stored != config.to_json():
            diff = sorted(k for k in stored.keys() | config.to_json().keys()
                          if stored.get(k) != config.to_json().get(k))
            raise RunDirectoryError(f"{str(path)!r} holds a run with another configuration (differs in {diff}); "
                                    "rerun the same command to resume it, or choose another --out")
        rd._read_rows()
        return rd

    def _read_rows(self) -> None:
        try:
            text = self.csv_path.read_text()
        except OSError as exc:
            raise RunDirectoryError(f"{self.csv_path} is missing or unreadable ({exc}); nothing was changed") from None
        if text and not text.endswith("\n"):
            raise RunDirectoryError(f"{self.csv_path} ends in a partial line (an interrupted write?); "
                                    "remove that last line to resume; nothing was changed")
        reader = csv.DictReader(text.splitlines())
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise RunDirectoryError(f"{self.csv_path} has unexpected columns; it was written by another version or "
                                    "edited; nothing was changed")
        for n, row in enumerate(reader, start=2):
            if None in row or any(row[c] is None for c in COLUMNS):
                raise RunDirectoryError(f"{self.csv_path} line {n} is malformed; nothing was changed")
            key = episode_key(row["env"], row["reference"], int(row["seed"]), spec_from_json(row["spec"]))
            if row["failed"] != "True" and not (self.episodes / f"{key}.npz").is_file():
                raise RunDirectoryError(f"{self.csv_path} line {n} refers to a missing episode file {key}.npz; "
                                        "nothing was changed")
            self.done[key] = row

    def write(self, key: str, row: dict[str, Any], ep: Episode | None) -> None:
        """Episode file first (atomic), then its row, flushed to disk."""
        if ep is not None:
            ep.save(self.episodes / f"{key}.npz")
        with open(self.csv_path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore").writerow(row)
            fh.flush()
            os.fsync(fh.fileno())
        self.done[key] = {k: str(row.get(k, "")) for k in COLUMNS}


def spec_from_json(text: str) -> AgentSpec:
    d = json.loads(text)
    d["options"] = tuple(tuple(o) for o in d.get("options", ()))
    return AgentSpec(**d)


def evaluate(config: EvalConfig, out: Path, agent_factory: AgentFactory, *, workers: int = 1,
             progress: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, str]]:
    """Run every episode of ``config`` not yet in ``out``; returns all rows of the run.

    Args:
        config: the evaluation matrix.
        out: run directory (created, or resumed when it holds the same configuration).
        agent_factory: builds agents, ``factory(name, env, model_params=..., **options)`` (``agents.make``).
        workers: processes; 1 runs in this process.
        progress: called with each finished row (and once per skipped episode with ``{"skipped": True}``).

    Raises:
        ValueError: unknown envs, references, agents or options (nothing is written).
        RunDirectoryError: ``out`` is unwritable, corrupted or holds another configuration.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    validate(config, agent_factory)
    rd = RunDirectory.open(Path(out), config)
    todo = []
    for job in config.jobs():
        key = episode_key(job[0], job[1], job[2], job[3])
        if key in rd.done:
            if progress:
                progress({"skipped": True})
            continue
        orphan = rd.episodes / f"{key}.npz"
        if orphan.is_file():  # written before an interruption, row missing: recover it
            try:
                ep = Episode.load(orphan)
            except Exception as exc:
                raise RunDirectoryError(f"episode file {orphan} is corrupted ({exc}); move it away to resume; "
                                        "nothing was changed") from None
            row = {"agent": job[3].name, "env": job[0], "reference": job[1], "seed": job[2], "failed": False,
                   "error": "", "spec": json.dumps(dataclasses.asdict(job[3]), default=list)}
            row.update(episode_metrics(ep, step=job[1] == "step"))
            rd.write(key, row, None)
            if progress:
                progress(row)
            continue
        todo.append((key, job))
    if workers == 1 or len(todo) <= 1:
        for key, job in todo:
            row, ep = run_job(job, config.duration, agent_factory)
            rd.write(key, row, ep)
            if progress:
                progress(row)
    else:
        # fork (POSIX) starts workers with the agents' compiled kernels and torch already loaded: 8.5 s
        # instead of 12.4 s for the default run with 2 workers; results are identical either way (tested)
        method = "fork" if "fork" in get_all_start_methods() else "spawn"
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context(method)) as pool:
            futures = {pool.submit(run_job, job, config.duration, agent_factory): key for key, job in todo}
            for fut in as_completed(futures):
                row, ep = fut.result()
                rd.write(futures[fut], row, ep)
                if progress:
                    progress(row)
    return list(rd.done.values())


def specs(names: Iterable[str], mismatches: Sequence[float] = (1.0,), input_disturbance: float = 0.0,
          measurement_noise: float = 0.0) -> tuple[AgentSpec, ...]:
    """Agent specs for names x mismatch factors (mismatch applies to model-based agents only)."""
    model_free = {"pid", "zero", "sac", "td3", "ppo"}  # mismatch is meaningless without a model
    out = []
    for name in names:
        for m in mismatches if name not in model_free else (1.0,):
            out.append(AgentSpec(name, mismatch=float(m), input_disturbance=input_disturbance,
                                 measurement_noise=measurement_noise))
    return tuple(out)

"""evaluate(): the env x reference x seed x agent-spec matrix, in parallel, resumable, on disk.

A run directory holds ``run.json`` (configuration, versions, git commit), ``metrics.csv`` (one row
per finished episode, appended and flushed as each finishes), ``episodes/*.npz`` (the Episode data,
written atomically before its row). Rerunning the same configuration on the same directory skips
finished episodes; an episode file without its row (an interrupted write) is recovered from the file.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import os
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.evaluation.episode import Episode, rollout
from nmpc_gym.evaluation.executors import Lost, make_executor
from nmpc_gym.evaluation.metrics import PER_INPUT, PER_OUTPUT, episode_metrics
from nmpc_gym.evaluation.provenance import git_commit, versions
from nmpc_gym.references import STEPS

ID_COLUMNS = ("agent", "env", "reference", "seed", "spec", "failed", "error")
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


def columns(ny: int, nu: int) -> tuple[str, ...]:
    """metrics.csv columns for plants with up to ny outputs and nu inputs (per-signal metrics suffixed _i)."""
    return (
        ID_COLUMNS
        + tuple(f"{m}_{i}" for m in PER_OUTPUT for i in range(ny))
        + tuple(f"{m}_{i}" for m in PER_INPUT for i in range(nu))
        + SCALAR_COLUMNS
    )


AgentFactory = Callable[..., Any]  # (name, env, model_params=..., **options) -> Agent


class RunDirectoryError(RuntimeError):
    """The output directory cannot be used (corrupted, another configuration, unwritable)."""


@dataclass(frozen=True)
class AgentSpec:
    """An agent and the conditions it is evaluated under.

    Attributes:
        agent: agent name for the factory (e.g. "nmpc").
        options: agent options as (key, value) pairs.
        mismatch: factor on one parameter of the agent's prediction model (``mismatch_field``); 1.0 is a
            perfect model.
        mismatch_field: the model parameter ``mismatch`` scales; None: the plant's ``mismatch_field``
            (pendulum m, Van der Pol mu, arm m2).
        plant_factors: (field, factor) pairs applied to the *true* plant (the env's params); prediction
            models stay nominal (unless ``mismatch`` says otherwise).
        input_disturbance: constant input disturbance added to the plant input (env units).
        measurement_noise: std of the noise on the observed state.
        dt: control period [s]; None: the env's. The env's preview is scaled to keep its length in
            seconds and its integration sub-steps to keep their length (at least 1); the agent's horizons
            come from ``options`` (the sweep fills them in, see ``agents.horizon_options``).
        latency: "0", "fixed:T" or "measured" for this spec; None: the run's ``EvalConfig.latency``.
        label: display name; default derived from the fields.
        preview: the env's reference preview [samples]; None: the env's (the horizon sweep sets it where an
            agent's horizon is longer than the env's preview). Left out of the spec's JSON when None, so
            specs written before this field existed read and name the same.
    """

    agent: str
    options: tuple[tuple[str, Any], ...] = ()
    mismatch: float = 1.0
    mismatch_field: str | None = None
    plant_factors: tuple[tuple[str, float], ...] = ()
    input_disturbance: float = 0.0
    measurement_noise: float = 0.0
    dt: float | None = None
    latency: str | None = None
    label: str | None = None
    preview: int | None = None

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        parts = [self.agent] + [f"{k}={v}" for k, v in self.options]
        if self.mismatch != 1.0:
            parts.append(f"model {self.mismatch_field + ' ' if self.mismatch_field else ''}x{self.mismatch:g}")
        parts += [f"plant {k} x{f:g}" for k, f in self.plant_factors]
        if self.dt is not None:
            parts.append(f"dt {self.dt:g}")
        if self.latency is not None:
            parts.append(f"latency {self.latency}")
        if self.input_disturbance:
            parts.append(f"dist {self.input_disturbance:g}")
        if self.measurement_noise:
            parts.append(f"noise {self.measurement_noise:g}")
        if self.preview is not None:
            parts.append(f"preview {self.preview}")
        return " ".join(parts)


def spec_dict(spec: AgentSpec) -> dict[str, Any]:
    """The spec as a dict for JSON, ``preview`` left out when None (the JSON of specs before that field)."""
    d = dataclasses.asdict(spec)
    if d["preview"] is None:
        del d["preview"]
    return d


@dataclass(frozen=True)
class EvalConfig:
    """The evaluation matrix. ``duration`` None keeps each env's default episode length; ``latency`` is
    "0", "fixed:T" (seconds) or "measured" (``parse_latency``)."""

    envs: tuple[str, ...]
    references: tuple[str, ...]
    seeds: tuple[int, ...]
    agents: tuple[AgentSpec, ...]
    duration: float | None = None
    latency: str = "0"

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["agents"] = [dict(spec_dict(a), options=[list(o) for o in a.options]) for a in self.agents]
        return json.loads(json.dumps(d))

    def jobs(self) -> list[tuple[str, str, int, AgentSpec]]:
        return [(e, r, s, a) for e in self.envs for r in self.references for s in self.seeds for a in self.agents]

    def columns(self) -> tuple[str, ...]:
        """metrics.csv columns for the plants of this run."""
        plants = [tracking_env(env_id).plant for env_id in self.envs]
        return columns(max(p.ny for p in plants), max(p.nu for p in plants))


def tracking_env(env_id: str, **kwargs: Any) -> TrackingEnv:
    """``gym.make(env_id).unwrapped``, checked to be an nmpc_gym tracking env."""
    try:
        env = gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"unknown env {env_id!r} ({exc}); register it first (nmpc_gym.register_plant_env)") from None
    if not isinstance(env.unwrapped, TrackingEnv):
        raise ValueError(f"{env_id!r} is not an nmpc_gym tracking env ({type(env.unwrapped).__name__})")
    return env.unwrapped


def episode_key(env_id: str, reference: str, seed: int, spec: AgentSpec) -> str:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in spec.name)
    return f"{env_id.split('/')[-1]}__{reference}__s{seed}__{safe}"


NOMINAL = AgentSpec("(nominal conditions)")  # only its conditions are read: nominal plant, no noise or delay


def validate(config: EvalConfig, agent_factory: AgentFactory) -> None:
    """Fail before anything runs: unknown envs, references, agents or options raise ValueError."""
    if not config.envs or not config.seeds or not config.agents or not config.references:
        raise ValueError("envs, references, seeds and agents must each list at least one value")
    parse_latency(config.latency)
    for env_id in config.envs:
        tracking_env(env_id)
    bad = [s for s in config.seeds if not isinstance(s, int) or isinstance(s, bool) or s < 0]
    if bad:
        raise ValueError(f"seeds must be integers >= 0 (Gymnasium's reset(seed=...)), got {bad}")
    if len({a.name for a in config.agents}) != len(config.agents):
        raise ValueError(f"agent specs must have distinct names, got {[a.name for a in config.agents]}")
    keys = [episode_key("e", "r", 0, a) for a in config.agents]
    if len(set(keys)) != len(keys):
        raise ValueError(
            f"agent names {[a.name for a in config.agents]} collide in the episode file names "
            "(characters other than letters, digits, '-', '_' and '.' become '_'); rename a label"
        )
    for env_id in config.envs:
        env = make_env(env_id, "step", NOMINAL, config)
        valid = list(env.unwrapped.reference_names)
        for ref in config.references:
            if ref not in valid:
                raise ValueError(f"unknown reference {ref!r} for {env_id}; valid: {valid}")
        for spec in config.agents:
            if not np.isfinite(spec.mismatch) or spec.mismatch <= 0:
                raise ValueError(f"mismatch must be a number > 0, got {spec.mismatch!r}")
            if spec.latency is not None:
                parse_latency(spec.latency)
            spec_env = make_env(env_id, "step", spec, config)  # validates disturbance, noise, plant factors, dt
            agent_factory(spec.agent, spec_env, model_params=model_params(spec_env, spec), **dict(spec.options))


def parse_latency(text: str) -> tuple[str, float]:
    """("fixed", T) for "0" or "fixed:T" (T >= 0 seconds), ("measured", 0.0) for "measured"."""
    if text == "measured":
        return "measured", 0.0
    value = text.split(":", 1)[1] if text.startswith("fixed:") else text
    try:
        T = float(value)
    except ValueError:
        T = -1.0
    if text != "0" and not text.startswith("fixed:") or not T >= 0 or T == float("inf"):
        raise ValueError(
            f"latency must be '0', 'fixed:T' with T >= 0 seconds (e.g. 'fixed:0.003') or 'measured', got {text!r}"
        )
    return "fixed", T


def spec_latency(spec: AgentSpec, config: EvalConfig) -> tuple[str, float]:
    return parse_latency(config.latency if spec.latency is None else spec.latency)


def make_env(env_id: str, reference: str, spec: AgentSpec, config: EvalConfig) -> gym.Env:
    kwargs: dict[str, Any] = {
        "reference": reference,
        "input_disturbance": spec.input_disturbance,
        "measurement_noise": spec.measurement_noise,
        "latency": spec_latency(spec, config)[1],
    }
    if config.duration is not None:
        kwargs["duration"] = config.duration
    if spec.plant_factors:  # the true plant changes, the task (what agents build models from) stays nominal
        plant = tracking_env(env_id).plant
        kwargs["randomize"] = {
            plant.mismatch_field if name is None else name: (float(f), float(f)) for name, f in spec.plant_factors
        }
    if spec.dt is not None:  # preview constant in seconds, integration sub-steps no longer than the env's
        nominal = tracking_env(env_id)
        dt = float(spec.dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a number > 0 (seconds), got {spec.dt!r}")
        kwargs.update(
            dt=dt,
            preview=max(1, round(nominal.task.preview * nominal.dt / dt)),
            substeps=max(1, int(np.ceil(nominal.task.substeps * dt / nominal.dt - 1e-9))),
        )
    if spec.preview is not None:
        kwargs["preview"] = int(spec.preview)
    return gym.make(env_id, **kwargs)


def model_params(env: gym.Env, spec: AgentSpec) -> Any:
    """The agent's model params: the nominal plant's (the task's) with ``spec.mismatch_field`` scaled by
    ``spec.mismatch``; None (the task's own) for a perfect model."""
    if spec.mismatch == 1.0:
        return None
    u = env.unwrapped
    return u.plant.scaled_params(u.task.params, spec.mismatch, spec.mismatch_field)


def _row(job: tuple[str, str, int, AgentSpec]) -> dict[str, Any]:
    env_id, reference, seed, spec = job
    return {
        "agent": spec.name,
        "env": env_id,
        "reference": reference,
        "seed": seed,
        "spec": json.dumps(spec_dict(spec), default=list),
        "failed": False,
        "error": "",
    }


def run_job(
    job: tuple[str, str, int, AgentSpec], config: EvalConfig, agent_factory: AgentFactory
) -> tuple[dict[str, Any], Episode | None]:
    """One episode -> (metrics row, Episode); an exception gives a failed row and no Episode."""
    env_id, reference, seed, spec = job
    row = _row(job)
    try:
        env = make_env(env_id, reference, spec, config)
        agent = agent_factory(spec.agent, env, model_params=model_params(env, spec), **dict(spec.options))
        ep = rollout(env, agent, seed, measured_latency=spec_latency(spec, config)[0] == "measured")
        row.update(episode_metrics(ep, step=reference in STEPS))
        return row, ep
    except Exception as exc:  # one failing episode must not stop the others
        row.update(failed=True, error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500])
        row["trace"] = traceback.format_exc()  # written to failures/<key>.txt, not to metrics.csv
        return row, None


@dataclass
class RunDirectory:
    """The files of one run; ``open`` creates it or checks it for a resume.

    ``done`` holds the finished (not failed) episodes by key. Failed episodes are not done: opening a
    run again drops their rows (metrics.csv is rewritten atomically) so that the rerun retries them.
    """

    path: Path
    columns: tuple[str, ...]
    done: dict[str, dict[str, str]] = field(default_factory=dict)
    failed: dict[str, dict[str, str]] = field(default_factory=dict)  # failed in this session

    @property
    def csv_path(self) -> Path:
        return self.path / "metrics.csv"

    @property
    def episodes(self) -> Path:
        return self.path / "episodes"

    @property
    def failures(self) -> Path:
        return self.path / "failures"

    @classmethod
    def open(cls, path: Path, config: EvalConfig) -> RunDirectory:
        path = Path(path)
        rd = cls(path, config.columns())
        meta_path = path / "run.json"
        try:
            path.mkdir(parents=True, exist_ok=True)
            rd.episodes.mkdir(exist_ok=True)
            probe = path / ".write_test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise RunDirectoryError(f"cannot write to the output directory {str(path)!r}: {exc}") from None
        existing = [p.name for p in path.iterdir() if p.name not in ("episodes", "study.toml")] + [
            p.name for p in rd.episodes.iterdir()
        ]  # a sweep writes its study file first
        if not meta_path.exists():
            if existing:
                raise RunDirectoryError(
                    f"{str(path)!r} is not empty but has no run.json: it is not a run directory "
                    "of this tool (or a corrupted one); choose another --out"
                )
            meta = {
                "config": config.to_json(),
                "versions": versions(),
                "git": git_commit(),
                # with the measured latency the applied inputs depend on this machine's act() times
                "bit_reproducible": all(spec_latency(s, config)[0] != "measured" for s in config.agents),
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            }
            meta_path.write_text(json.dumps(meta, indent=2))
            with open(rd.csv_path, "w", newline="") as fh:
                csv.writer(fh).writerow(rd.columns)
            return rd
        try:
            meta = json.loads(meta_path.read_text())
            stored = meta["config"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise RunDirectoryError(
                f"{meta_path} is corrupted ({exc}); nothing was changed; choose another --out"
            ) from None
        if stored != config.to_json():
            diff = sorted(
                k for k in stored.keys() | config.to_json().keys() if stored.get(k) != config.to_json().get(k)
            )
            raise RunDirectoryError(
                f"{str(path)!r} holds a run with another configuration (differs in {diff}); "
                "rerun the same command to resume it, or choose another --out"
            )
        rd._read_rows()
        return rd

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
        if tuple(reader.fieldnames or ()) != self.columns:
            raise RunDirectoryError(
                f"{self.csv_path} has unexpected columns; it was written by another version or "
                "edited; nothing was changed"
            )
        failed = 0
        for n, row in enumerate(reader, start=2):
            if None in row or any(row[c] is None for c in self.columns):
                raise RunDirectoryError(f"{self.csv_path} line {n} is malformed; nothing was changed")
            key = episode_key(row["env"], row["reference"], int(row["seed"]), spec_from_json(row["spec"]))
            if row["failed"] == "True":
                failed += 1
                continue
            if not (self.episodes / f"{key}.npz").is_file():
                raise RunDirectoryError(
                    f"{self.csv_path} line {n} refers to a missing episode file {key}.npz; nothing was changed"
                )
            self.done[key] = row
        if failed:  # forget failed episodes so that they run again
            tmp = self.csv_path.with_name("metrics.csv.tmp")
            with open(tmp, "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=self.columns)
                writer.writeheader()
                writer.writerows(self.done.values())
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.csv_path)

    def write(self, key: str, row: dict[str, Any], ep: Episode | None) -> None:
        """Episode file first (atomic), then its row, flushed to disk; a failure's traceback to failures/."""
        row = dict(row)
        trace = row.pop("trace", None)
        unknown = sorted(set(row) - set(self.columns))
        if unknown:
            raise RunDirectoryError(f"row for {key} has values for columns this run does not have: {unknown}")
        if ep is not None:
            ep.save(self.episodes / f"{key}.npz")
        if trace:
            self.failures.mkdir(exist_ok=True)
            (self.failures / f"{key}.txt").write_text(trace)
        with open(self.csv_path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=self.columns).writerow(row)
            fh.flush()
            os.fsync(fh.fileno())
        (self.failed if row.get("failed") is True else self.done)[key] = {k: str(row.get(k, "")) for k in self.columns}


def spec_from_json(text: str) -> AgentSpec:
    d = json.loads(text)
    d["options"] = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in d.get("options", ()))
    d["plant_factors"] = tuple(tuple(o) for o in d.get("plant_factors", ()))
    return AgentSpec(**d)


def evaluate(
    config: EvalConfig,
    out: Path,
    agent_factory: AgentFactory,
    *,
    workers: int = 1,
    executor: Any = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    validated: bool = False,
) -> list[dict[str, str]]:
    """Run every episode of ``config`` not yet in ``out``; returns all rows of the run.

    Failed episodes of an earlier run in ``out`` are retried.

    Args:
        config: the evaluation matrix.
        out: run directory (created, or resumed when it holds the same configuration).
        agent_factory: builds agents, ``factory(name, env, model_params=..., **options)`` (``agents.make``).
        workers: processes of the default executor; 1 runs in this process.
        executor: where the episodes run (``executors.make_executor``: local pool or Ray); default the
            local one with ``workers`` processes. Fork-started local workers begin with the compiled
            kernels and torch loaded (8.5 s instead of 12.4 s for the default run with 2 workers).
        progress: called with each finished row (and once per skipped episode with ``{"skipped": True}``).
        validated: the caller already ran ``validate(config, agent_factory)`` (it builds every agent once).

    Raises:
        ValueError: unknown envs, references, agents or options (nothing is written).
        RunDirectoryError: ``out`` is unwritable, corrupted or holds another configuration.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if not validated:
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
                raise RunDirectoryError(
                    f"episode file {orphan} is corrupted ({exc}); move it away to resume; nothing was changed"
                ) from None
            row = _row(job)
            row.update(episode_metrics(ep, step=job[1] in STEPS))
            rd.write(key, row, None)
            if progress:
                progress(row)
            continue
        todo.append((key, job))
    if executor is None:
        executor = make_executor("local", 1 if len(todo) <= 1 else workers)
    jobs = dict(todo)
    for key, outcome in executor.map(functools.partial(run_job, config=config, agent_factory=agent_factory), todo):
        if isinstance(outcome, Lost):  # the worker died (twice): the episode is recorded as failed
            row, ep = _row(jobs[key]), None
            row.update(failed=True, error=outcome.message)
        else:
            row, ep = outcome
        rd.write(key, row, ep)
        if progress:
            progress(row)
    return list(rd.done.values()) + list(rd.failed.values())


def specs(
    names: Iterable[str],
    model_based: Callable[[str], bool],
    mismatches: Sequence[float] = (1.0,),
    input_disturbance: float = 0.0,
    measurement_noise: float = 0.0,
) -> tuple[AgentSpec, ...]:
    """Agent specs for names x mismatch factors; mismatch applies to the agents ``model_based(name)`` says
    have a prediction model (e.g. ``agents.is_model_based``)."""
    out = []
    for name in names:
        for m in mismatches if model_based(name) else (1.0,):
            out.append(
                AgentSpec(
                    name, mismatch=float(m), input_disturbance=input_disturbance, measurement_noise=measurement_noise
                )
            )
    return tuple(out)

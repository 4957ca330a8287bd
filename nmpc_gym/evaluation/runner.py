"""evaluate(): the env x reference x seed x variant matrix, in parallel, resumable, on disk.

The matrix is an ``EvalConfig`` (``spec``), its files a ``RunDirectory`` (``run_directory``), its envs come
from ``scenario``; this module validates a matrix, runs one episode (``run_job``) and runs the whole matrix
on an executor, writing each episode as it finishes (``evaluate``).
"""

from __future__ import annotations

import functools
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.evaluation.episode import Episode, rollout
from nmpc_gym.evaluation.executors import Lost, make_executor
from nmpc_gym.evaluation.metrics import episode_metrics
from nmpc_gym.evaluation.run_directory import Row, RunDirectory, RunDirectoryError, episode_key, job_row
from nmpc_gym.evaluation.scenario import (
    is_callable_reference,
    make_env,
    model_params,
    resolve_reference,
    tracking_env,
)
from nmpc_gym.evaluation.spec import NOMINAL_CONDITIONS, EvalConfig, Variant, latency_conditions
from nmpc_gym.references import STEPS

AgentFactory = Callable[..., Any]  # (name, env, model_params=..., **options) -> Agent


def validate(config: EvalConfig, agent_factory: AgentFactory) -> None:
    """Fail before anything runs: unknown envs, references, agents or options raise ValueError."""
    if not config.envs or not config.seeds or not config.variants or not config.references:
        raise ValueError("envs, references, seeds and variants must each list at least one value")
    for env_id in config.envs:
        tracking_env(env_id)
    bad = [s for s in config.seeds if not isinstance(s, int) or isinstance(s, bool) or s < 0]
    if bad:
        raise ValueError(f"seeds must be integers >= 0 (Gymnasium's reset(seed=...)), got {bad}")
    if len({a.name for a in config.variants}) != len(config.variants):
        raise ValueError(f"variants must have distinct names, got {[a.name for a in config.variants]}")
    keys = [episode_key("e", "r", 0, a) for a in config.variants]
    if len(set(keys)) != len(keys):
        raise ValueError(
            f"variant names {[a.name for a in config.variants]} collide in the episode file names "
            "(characters other than letters, digits, '-', '_' and '.' become '_'); rename a label"
        )
    for env_id in config.envs:
        env = make_env(env_id, "step", NOMINAL_CONDITIONS, config)
        nominal: Any = env.unwrapped  # a TrackingEnv (validated above)
        valid = list(nominal.reference_names)
        for ref in config.references:
            if is_callable_reference(ref):
                resolve_reference(ref)
            elif ref not in valid:
                raise ValueError(f"unknown reference {ref!r} for {env_id}; valid: {valid}")
        for variant in config.variants:
            if not np.isfinite(variant.mismatch) or variant.mismatch <= 0:
                raise ValueError(f"mismatch must be a number > 0, got {variant.mismatch!r}")
            variant_env = make_env(env_id, "step", variant, config)  # validates disturbance, noise, plant factors, dt
            agent_factory(
                variant.agent, variant_env, model_params=model_params(variant_env, variant), **dict(variant.options)
            )


def run_job(
    job: tuple[str, str, int, Variant], config: EvalConfig, agent_factory: AgentFactory
) -> tuple[dict[str, Any], Episode | None]:
    """One episode -> (metrics row, Episode); an exception gives a failed row and no Episode."""
    env_id, reference, seed, variant = job
    row = job_row(job)
    try:
        env = make_env(env_id, reference, variant, config)
        agent = agent_factory(variant.agent, env, model_params=model_params(env, variant), **dict(variant.options))
        ep = rollout(env, agent, seed, measured_latency=latency_conditions(variant, config)[1])
        row.update(episode_metrics(ep, step=reference in STEPS))
        return row, ep
    except Exception as exc:  # one failing episode must not stop the others
        row.update(failed=True, error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500])
        row["trace"] = traceback.format_exc()  # written to failures/<key>.txt, not to metrics.csv
        return row, None


def evaluate(
    config: EvalConfig,
    out: Path,
    agent_factory: AgentFactory,
    *,
    workers: int = 1,
    executor: Any = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    validated: bool = False,
    accept_changed_code: bool = False,
) -> list[Row]:
    """Run every episode of ``config`` not yet in ``out``; returns all rows of the run (cells as strings,
    ``failed`` a bool, as ``report.read_rows`` reads them).

    Failed episodes of an earlier run in ``out`` are retried.

    Args:
        config: the evaluation matrix.
        out: run directory (created, or resumed when it holds the same configuration).
        agent_factory: builds agents, ``factory(name, env, model_params=..., **options)`` (``agents.make``).
        workers: processes of the default executor; 1 runs in this process.
        executor: where the episodes run (``executors.make_executor``: local pool or Ray); default the
            local one with ``workers`` processes (fork-started where the platform allows, so that the
            workers begin with the compiled kernels and torch already loaded).
        progress: called with each finished row (and once per skipped episode with ``{"skipped": True}``).
        validated: the caller already ran ``validate(config, agent_factory)`` (it builds every agent once).
        accept_changed_code: resume ``out`` even when other code than the running code's made it (its run.json
            code fingerprint differs, or it has none; ``RunDirectory.open``); otherwise that is refused.

    Raises:
        ValueError: unknown envs, references, agents or options (nothing is written).
        RunDirectoryError: ``out`` is in use by another process, unwritable, corrupted, holds another
            configuration or rows that are not episodes of this one, or was made by other code (the message names
            the files) and ``accept_changed_code`` is False.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    RunDirectory.check_free(Path(out))  # a run in use refuses at once, before the agents are built
    if not validated:
        validate(config, agent_factory)
    with RunDirectory.open(Path(out), config, accept_changed_code=accept_changed_code) as rd:
        return _run(config, rd, agent_factory, workers, executor, progress)


def _run(
    config: EvalConfig,
    rd: RunDirectory,
    agent_factory: AgentFactory,
    workers: int,
    executor: Any,
    progress: Callable[[dict[str, Any]], None] | None,
) -> list[Row]:
    ep: Episode | None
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
            row = job_row(job)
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
            row, ep = job_row(jobs[key]), None
            row.update(failed=True, error=outcome.message)
        else:
            row, ep = outcome
        rd.write(key, row, ep)
        if progress:
            progress(row)
    return list(rd.done.values()) + list(rd.failed.values())


def variants(
    names: Iterable[str],
    model_based: Callable[[str], bool],
    mismatches: Sequence[float] = (1.0,),
    input_disturbance: float = 0.0,
    measurement_noise: float = 0.0,
) -> tuple[Variant, ...]:
    """Variants for names x mismatch factors; mismatch applies to the agents ``model_based(name)`` says
    have a prediction model (e.g. ``agents.is_model_based``)."""
    out = []
    for name in names:
        for m in mismatches if model_based(name) else (1.0,):
            out.append(
                Variant(
                    name, mismatch=float(m), input_disturbance=input_disturbance, measurement_noise=measurement_noise
                )
            )
    return tuple(out)

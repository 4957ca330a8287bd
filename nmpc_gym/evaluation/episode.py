"""Episode records and the closed-loop rollout that produces them."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.evaluation.protocol import Agent


@dataclass
class Episode:
    """One closed-loop episode. T control periods; arrays indexed by sample k = 0..T (or 0..T-1).

    Attributes:
        times: (T + 1,) [s]; states: (T + 1, nx) true states; outputs: (T + 1, ny) true outputs;
        references: (T + 1, ny); actions: (T, nu) the agent's inputs (before saturation by the env);
        rewards: (T,); compute_times: (T,) act() wall times [s]; fallbacks: (T,) True where the agent
        used its safe fallback; saturated: (T,) True where the env saturated the input.
        terminated: the env ended the episode (divergence); dt: control period [s]; u_max: (nu,).
    """

    times: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    references: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    compute_times: np.ndarray
    fallbacks: np.ndarray
    saturated: np.ndarray
    terminated: bool
    dt: float
    u_max: np.ndarray

    def save(self, path: Path) -> None:
        """Write a compressed .npz atomically (a temporary file renamed into place)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            arrays: dict[str, Any] = {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> Episode:
        with np.load(path) as data:
            values: dict[str, Any] = {f.name: data[f.name] for f in fields(cls)}
        values["terminated"] = bool(values["terminated"])
        values["dt"] = float(values["dt"])
        return cls(**values)


def rollout(
    env: gym.Env, agent: Agent, seed: int, options: dict[str, Any] | None = None, *, measured_latency: bool = False
) -> Episode:
    """Run one episode of ``agent`` on ``env`` from ``env.reset(seed=seed)``.

    The agent sees only the observations; the record keeps the true states from ``info``. With
    ``measured_latency`` each input is applied after the agent's measured act() time of that step
    (``TrackingEnv.set_latency``; not bit-reproducible); the env's own ``latency`` otherwise.
    """
    tracking: Any = env.unwrapped  # a TrackingEnv (its task and set_latency)
    task = tracking.task
    obs, info = env.reset(seed=seed, options=options)
    agent.reset(seed=seed)
    states, refs, times = [info["state"]], [info["reference"]], [info["time"]]
    actions, rewards, cts, fbs, sats = [], [], [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        t0 = time.perf_counter()
        u = np.asarray(agent.act(obs), dtype=np.float64)
        wall = time.perf_counter() - t0
        last = getattr(agent, "last_info", {}) or {}
        cts.append(float(last.get("compute_time", wall)))
        fbs.append(last.get("fallback") is not None)
        if measured_latency:
            tracking.set_latency(cts[-1])
        obs, reward, terminated, truncated, info = env.step(u)
        actions.append(u)
        rewards.append(reward)
        sats.append(info["saturated"])
        states.append(info["state"])
        refs.append(info["reference"])
        times.append(info["time"])
    states_a = np.array(states)
    return Episode(
        times=np.array(times),
        states=states_a,
        outputs=states_a[:, task.output_index],
        references=np.array(refs),
        actions=np.array(actions),
        rewards=np.array(rewards),
        compute_times=np.array(cts),
        fallbacks=np.array(fbs, dtype=bool),
        saturated=np.array(sats, dtype=bool),
        terminated=bool(terminated),
        dt=float(task.dt),
        u_max=np.asarray(task.u_max, float),
    )

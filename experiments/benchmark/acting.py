"""The ``agents`` and ``qp`` parts: act() times of every agent on every env, and rti's QP solvers on the arm.

Agents: every MPC/PID agent with its default horizons closes the loop on each env for ``--episodes`` episodes of
the "irregular_fixed" reference (after one warm-up episode for the JIT); act() times are reported as p50 / p95 /
max, next to a fixed probe workload timed after every act (the machine's own outliers).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

import agents
import nmpc_gym
from nmpc_gym.evaluation.episode import rollout
from nmpc_gym.evaluation.metrics import episode_metrics

# p50 act() targets [ms]: nMPC and SnMPC 0.1 on the SISO plants and 0.2 on the arm, PIDnMPC 0.03
# the CasADi real-time iteration rti 0.4 / 0.4 / 1.0 at N = 30, the compiled Gauss-Newton gnmpc
# 0.1 / 0.1 / 0.2 at N = 30; nlmpc (IPOPT) has no target
AGENT_TARGETS_MS = {
    "nmpc": (0.1, 0.1, 0.2),
    "snmpc": (0.1, 0.1, 0.2),
    "pidnmpc": (0.03, 0.03, 0.03),
    "rti": (0.4, 0.4, 1.0),
    "gnmpc": (0.1, 0.1, 0.2),
}
BENCH_AGENTS = ("nmpc", "snmpc", "pidnmpc", "pid", "dmc", "gnmpc", "rti", "nlmpc")
_PROBE = np.random.default_rng(0).normal(size=(64, 64)), np.ones(64)


def probe() -> float:
    """Wall time [s] of a fixed few-microsecond workload (a 64 x 64 matrix-vector product and a sum), timed
    in the same loop as the agents: an outlier here is the machine's (scheduling, interrupts), not an agent's."""
    t0 = time.perf_counter()
    float(np.sum(_PROBE[0] @ _PROBE[1]))
    return time.perf_counter() - t0


def agent_act_times(
    env_id: str, name: str, episodes: int, seed: int = 0, **options: Any
) -> tuple[np.ndarray, np.ndarray]:
    """act() wall times [s] of one agent (with ``options``) over ``episodes`` closed-loop episodes (after a
    warm-up one), run by the harness's ``rollout``, and the machine's ``probe`` timed right after each act()."""
    env = gym.make(env_id, reference="irregular_fixed")
    agent = Probed(agents.make(name, env, **options))
    rollout(env, agent, seed=seed)  # warm-up, not counted
    agent.probes.clear()
    times = [rollout(env, agent, seed=seed + ep).compute_times for ep in range(1, episodes + 1)]
    return np.concatenate(times), np.array(agent.probes)


class Probed:
    """An agent that times ``probe()`` after each act() of the agent it wraps (in the same loop)."""

    def __init__(self, agent) -> None:
        self.agent, self.probes = agent, []

    @property
    def last_info(self) -> dict:
        return self.agent.last_info

    def reset(self, *, seed: int | None = None) -> None:
        self.agent.reset(seed=seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        u = self.agent.act(obs)
        self.probes.append(probe())
        return u


def act_summary(times_s: np.ndarray, probes_s: np.ndarray) -> dict:
    """p50 / p95 / max of the act() times, acts above 1 ms, and the same for the probe timed beside them."""
    t, q = times_s * 1e3, probes_s * 1e3
    return {
        "p50_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(t.max()),
        "over_1ms": int(np.sum(t > 1.0)),
        "acts": int(t.size),
        "probe_p50_ms": float(np.median(q)),
        "probe_max_ms": float(q.max()),
        "probe_over_1ms": int(np.sum(q > 1.0)),
    }


def bench_agents(episodes: int) -> dict:
    """act() times of every agent at its defaults on every env; where a plant's default horizon differs from
    the config's own (the horizon before per-plant defaults, ``agents.default_horizon``), also at that one,
    in the same run: ``<name> <env> config horizon N`` and ``new_over_config_p50`` (what the robustness costs)."""
    rows = {}
    for name in BENCH_AGENTS:
        for i, env_id in enumerate(nmpc_gym.ENV_IDS):
            row = act_summary(*agent_act_times(env_id, name, episodes))
            if name in AGENT_TARGETS_MS:
                row["target_p50_ms"] = AGENT_TARGETS_MS[name][i]
                row["ok"] = row["p50_ms"] <= row["target_p50_ms"]
            task = gym.make(env_id).unwrapped.task
            old, new = agents.default_horizon(name), agents.plant_horizon(name, task)
            row["horizon"] = new
            rows[f"{name} {env_id}"] = row
            if old is not None and new != old:
                before = act_summary(*agent_act_times(env_id, name, episodes, horizon=old))
                before["horizon"] = old
                rows[f"{name} {env_id} config horizon {old}"] = before
                row["new_over_config_p50"] = row["p50_ms"] / before["p50_ms"]
    return rows


def rti_over_gnmpc(rows: dict) -> dict:
    """p50 of rti over gnmpc's on each env, from the agents part's rows (gnmpc at least 4x faster in one run)."""
    return {env: rows[f"rti {env}"]["p50_ms"] / rows[f"gnmpc {env}"]["p50_ms"] for env in nmpc_gym.ENV_IDS}


def measure_agents(args: argparse.Namespace) -> dict:
    """The agents part's record: the act() times and ``rti_over_gnmpc_p50``."""
    rows = bench_agents(args.episodes)
    return {"agents": rows, "rti_over_gnmpc_p50": rti_over_gnmpc(rows)}


def show_agents(results: dict) -> None:
    """The agents part's table and the rti / gnmpc ratios."""
    print(
        f"\n{'agent env':40s} {'p50 ms':>8s} {'p95 ms':>8s} {'max ms':>8s} {'target':>8s} {'>1 ms':>6s} "
        f"{'probe max':>9s} {'probe >1 ms':>11s}"
    )
    for key, row in results["agents"].items():
        target = f"<={row['target_p50_ms']:.2f}" if "target_p50_ms" in row else ""
        flag = "" if row.get("ok", True) else "  ABOVE TARGET"
        print(
            f"{key:40s} {row['p50_ms']:8.4f} {row['p95_ms']:8.4f} {row['max_ms']:8.3f} {target:>8s} "
            f"{row['over_1ms']:6d} {row['probe_max_ms']:9.3f} {row['probe_over_1ms']:11d}{flag}"
        )
    for env, ratio in results["rti_over_gnmpc_p50"].items():
        print(f"rti / gnmpc p50 on {env}: {ratio:.2f}x")


def bench_qp_solvers() -> dict:
    """rti's act() on the arm ("irregular_fixed", a 3 s episode after a 1 s warm-up one) with each QP solver
    CasADi ships that rti offers: p50 / max, fallbacks (failed QPs) and the episode's nRMSE (a failing
    solver shows up there)."""
    from agents.nlmpc import QP_SOLVERS

    rows = {}
    env_id = nmpc_gym.ENV_IDS[2]
    for solver in QP_SOLVERS:
        agent = agents.make("rti", gym.make(env_id), qp_solver=solver)
        for duration in (1.0, 3.0):  # a warm-up episode, then the timed one
            ep = rollout(gym.make(env_id, reference="irregular_fixed", duration=duration), agent, seed=0)
        t, fallbacks, term = ep.compute_times * 1e3, int(ep.fallbacks.sum()), ep.terminated
        nrmse = episode_metrics(ep, step=False)["nrmse_worst"]
        rows[solver] = {
            "p50_ms": float(np.median(t)),
            "max_ms": float(t.max()),
            "fallbacks": fallbacks,
            "steps": len(t),
            "nrmse": float(nrmse),
            "terminated": bool(term),
        }
    return rows


def measure_qp(args: argparse.Namespace) -> dict:
    """The qp part's record: ``{"qp_solvers": rows}``."""
    return {"qp_solvers": bench_qp_solvers()}


def show_qp(results: dict) -> None:
    """The qp part's table."""
    print(f"\n{'rti QP solver (arm)':20s} {'p50 ms':>8s} {'max ms':>8s} {'fallbacks':>10s} {'nRMSE':>8s}")
    for solver, row in results["qp_solvers"].items():
        print(
            f"{solver:20s} {row['p50_ms']:8.3f} {row['max_ms']:8.2f} {row['fallbacks']:5d}/{row['steps']:<4d} "
            f"{row['nrmse']:8.4f}{'  terminated' if row['terminated'] else ''}"
        )

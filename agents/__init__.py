"""Controllers for nmpc_gym tasks, built with ``agents.make(name, env, **options)``.

Names: "nmpc", "pidnmpc", "snmpc" (Wilson, Charest & Dubay 2016), "pid", "dmc" (linear DMC), "zero",
and the SB3 baselines "sac", "td3", "ppo" (trained models; see agents.rl).
Every agent builds its prediction model from the env's public task description
(``env.unwrapped.task``); ``model_params=`` gives it a mismatched model.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from agents.base import AgentBase, ZeroAgent, make_config
from agents.linear import DMCConfig, LinearDMC, PIDAgent, PIDConfig, PIDnMPC, PIDnMPCConfig
from agents.nonlinear import NMPCConfig, NonlinearDMC, SnMPCConfig, make_nmpc, make_snmpc
from nmpc_gym.dynamics import PlantParams
from nmpc_gym.envs.base import TrackingTask

AGENT_NAMES = ("nmpc", "pidnmpc", "snmpc", "pid", "dmc", "zero", "sac", "td3", "ppo")
MODEL_FREE = ("pid", "zero", "sac", "td3", "ppo")

_CONFIGS = {"nmpc": NMPCConfig, "snmpc": SnMPCConfig, "pidnmpc": PIDnMPCConfig, "pid": PIDConfig,
            "dmc": DMCConfig}


def task_of(env: gym.Env | TrackingTask) -> TrackingTask:
    """The task description of an nmpc_gym env (wrapped or not), or the task itself."""
    if isinstance(env, TrackingTask):
        return env
    task = getattr(getattr(env, "unwrapped", None), "task", None)
    if not isinstance(task, TrackingTask):
        raise ValueError(f"expected an nmpc_gym env or TrackingTask, got {env!r}")
    return task


def make(name: str, env: gym.Env | TrackingTask, *, model_params: PlantParams | None = None,
         **options: Any) -> AgentBase:
    """Build an agent for an env.

    Args:
        name: one of ``AGENT_NAMES``.
        env: an nmpc_gym env (or its ``TrackingTask``).
        model_params: params of the agent's prediction model (default: the env's true params).
        **options: fields of the agent's config class (``NMPCConfig``, ``SnMPCConfig``,
            ``PIDnMPCConfig``, ``PIDConfig``, ``DMCConfig``).

    Raises:
        ValueError: for an unknown name or option, or invalid values.
    """
    if name not in AGENT_NAMES:
        raise ValueError(f"unknown agent {name!r}; valid names: {list(AGENT_NAMES)}")
    task = task_of(env)
    if model_params is not None and type(model_params) is not type(task.params):
        raise ValueError(f"model_params must be a {type(task.params).__name__}, got {type(model_params).__name__}")
    if model_params is not None and name in MODEL_FREE:
        raise ValueError(f"agent {name!r} has no prediction model; model_params applies to "
                         f"{[n for n in AGENT_NAMES if n not in MODEL_FREE]}")
    if name == "zero":
        if options:
            raise ValueError(f"unknown option(s) {sorted(options)} for agent 'zero'; it takes none")
        return ZeroAgent(task)
    if name in ("sac", "td3", "ppo"):
        from agents.rl import RLAgent  # torch/SB3 only when asked for

        unknown = sorted(set(options) - {"model_path"})
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for agent {name!r}; valid options: ['model_path']")
        env_id = getattr(getattr(getattr(env, "unwrapped", None), "spec", None), "id", None) or \
            getattr(getattr(env, "spec", None), "id", None)
        if env_id is None:
            raise ValueError(f"agent {name!r} needs an env made with gym.make (to find its model), got {env!r}")
        return RLAgent(task, name, env_id, options.get("model_path"))
    cfg = make_config(_CONFIGS[name], options, name)
    if name == "pid":
        return PIDAgent(task, cfg)
    model = task.make_model(model_params, getattr(cfg, "substeps", None))
    if name == "nmpc":
        return make_nmpc(model, task, cfg)
    if name == "snmpc":
        return make_snmpc(model, task, cfg)
    if name == "dmc":
        return LinearDMC(model, task, cfg)
    return PIDnMPC(model, task, cfg)


__all__ = ["AGENT_NAMES", "AgentBase", "NonlinearDMC", "make", "task_of"]

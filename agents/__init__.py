"""Controllers for nmpc_gym tasks, built with ``agents.make(name, env, **options)``.

Names: "nmpc", "pidnmpc", "snmpc" (Wilson, Charest & Dubay 2016), "pid", "dmc" (linear DMC), "zero",
the full-NMPC yardsticks "nlmpc" (IPOPT) and "rti" (real-time iteration; both need the nlmpc extra,
CasADi), "gnmpc" (the compiled Gauss-Newton NMPC grown from the DMC core), and the SB3 baselines "sac",
"td3", "ppo", "ppo_residual" (a bounded correction of PID) and "ppo_dr" (domain randomisation: trained with
a constant input disturbance drawn per episode and a short error/input history) (trained models; see agents.rl).
Every agent builds its prediction model from the env's public task description
(``env.unwrapped.task``); ``model_params=`` gives it a mismatched model.

Layout: ``dmc_core.py`` the DMC core (dynamic matrix, moves, Eq. 4 bookkeeping), ``qp.py`` the box QP,
``correction.py`` the model correction (output bias and disturbance estimate, ``disturbance.py``), ``costs.py``
the horizon costs, ``nmpc.py`` nMPC and SnMPC, ``pidnmpc.py``, ``pid.py``, ``lineardmc.py`` (the agent "dmc"),
``nlmpc.py`` full NMPC (CasADi), ``gnmpc.py``, ``observer.py`` the state estimator and delay compensation every
model-based agent offers (``EstimatorTuning``: ``estimator``, ``delay_compensation``, ``position_noise``,
``process_noise``), ``rl/`` the SB3 adapter (``policy``), its features and training, ``base.py`` what every agent
shares.
"""

from __future__ import annotations

import math
from pathlib import Path
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym

from agents.base import (
    AgentBase,
    ZeroAgent,
    build_config,
    compile_notice,
    option_defaults,
    option_names,
    sets_option,
)
from agents.gnmpc import GNMPCConfig, make_gnmpc
from agents.lineardmc import DMCConfig, LinearDMC
from agents.nlmpc import NLMPCConfig, RTIConfig, make_nlmpc, make_rti
from agents.nmpc import NMPCConfig, NonlinearDMC, SnMPCConfig, make_nmpc, make_snmpc
from agents.observer import EstimatorTuning, FilterDisturbance, Observer
from agents.pid import PIDAgent, PIDConfig
from agents.pidnmpc import PIDnMPC, PIDnMPCConfig
from agents.rl.policy import RL_AGENTS
from nmpc_gym.task import TrackingTask
from nmpc_gym.plants.base import Plant, PlantParams


@dataclass(frozen=True)
class _Entry:
    config: type | None  # None: no options (zero) or the RL adapter's own
    build: Callable[..., AgentBase] | None
    model_based: bool  # has a prediction model (model_params applies; the harness sweeps mismatch)


_AGENTS: dict[str, _Entry] = {
    "nmpc": _Entry(NMPCConfig, make_nmpc, True),
    "pidnmpc": _Entry(PIDnMPCConfig, PIDnMPC, True),
    "snmpc": _Entry(SnMPCConfig, make_snmpc, True),
    "pid": _Entry(PIDConfig, None, False),
    "dmc": _Entry(DMCConfig, LinearDMC, True),
    "gnmpc": _Entry(GNMPCConfig, make_gnmpc, True),
    "nlmpc": _Entry(NLMPCConfig, make_nlmpc, True),
    "rti": _Entry(RTIConfig, make_rti, True),
    "zero": _Entry(None, None, False),
    **{algo: _Entry(None, None, False) for algo in RL_AGENTS},
}
AGENT_NAMES = tuple(_AGENTS)


def _entry(name: str) -> _Entry:
    if name not in _AGENTS:
        raise ValueError(f"unknown agent {name!r}; valid names: {list(AGENT_NAMES)}")
    return _AGENTS[name]


def is_model_based(name: str) -> bool:
    """Whether agent ``name`` has a prediction model (and so takes ``model_params``)."""
    return _entry(name).model_based


def is_learned(name: str) -> bool:
    """Whether agent ``name`` is a trained policy (tied to the control period it was trained at)."""
    _entry(name)
    return name in RL_AGENTS


def options_of(name: str) -> list[str]:
    """The valid keyword options of agent ``name``."""
    entry = _entry(name)
    if name in RL_AGENTS:
        return ["model_path"]
    return option_names(entry.config) if entry.config is not None else []


# options counted in control periods that describe a span of time (the step-response length, the limits
# plan's horizon and move samples); the prediction horizon is one too, but it is set in seconds
# (``default_horizon_s``) and converted at the env's dt by ``make``; the number of moves (control_horizon) is not
TIME_OPTIONS = ("model_horizon", "limit_horizon", "limit_moves")


def horizon_options(name: str, factor: float) -> dict[str, Any]:
    """Options that keep agent ``name``'s time spans constant in seconds when the period shrinks by ``factor``
    (factor = old dt / new dt): every ``TIME_OPTIONS`` default times ``factor``, rounded, at least 1. The
    prediction horizon needs none: ``make`` sets it from seconds at the env's dt."""
    entry = _entry(name)
    if entry.config is None:
        return {}
    defaults = option_defaults(entry.config)
    out: dict[str, Any] = {}
    for key in TIME_OPTIONS:
        if key not in defaults:
            continue
        if key == "limit_moves":  # strictly increasing samples from 0, below the scaled limit_horizon
            top = max(2, round(defaults["limit_horizon"] * factor))
            out[key] = tuple(sorted({min(round(m * factor), top - 1) for m in defaults[key]}))
        else:
            out[key] = max(2 if key == "limit_horizon" else 1, round(defaults[key] * factor))
    return out


# the option that sets each agent's prediction horizon [control periods]: N of nMPC, PIDnMPC and SnMPC (the paper's Nu),
# and the full NMPCs' N (gnmpc, rti, nlmpc)
HORIZON_OPTION = "horizon"
# the period of a config's own default horizon: an agent a plant gives no horizon (``Plant.horizons``) predicts
# over its config's ``horizon`` periods of this length (the envs' default dt)
FALLBACK_DT = 0.01


def horizon_agents() -> tuple[str, ...]:
    """The agents whose prediction horizon the ``horizon`` sweep sets (those with a ``horizon`` option)."""
    return tuple(n for n, e in _AGENTS.items() if e.config is not None and HORIZON_OPTION in option_defaults(e.config))


def default_horizon(name: str) -> int | None:
    """Agent ``name``'s config default prediction horizon [control periods]; None if it has none (PID, RL,
    zero). What ``make`` applies is ``default_horizon_s`` (per plant) at the env's dt."""
    entry = _entry(name)
    if entry.config is None:
        return None
    return option_defaults(entry.config).get(HORIZON_OPTION)


def default_horizon_s(name: str, plant: Plant | None = None) -> float | None:
    """Agent ``name``'s default prediction horizon [s] on ``plant``: the plant's ``horizons[name]`` (the horizon
    study's recommendation), else the config's default in periods of ``FALLBACK_DT``; None if it has no
    horizon."""
    n = default_horizon(name)
    if n is None:
        return None
    if plant is not None and name in plant.horizons:
        return float(plant.horizons[name])
    return round(n * FALLBACK_DT, 9)


def plant_horizon(name: str, task: TrackingTask) -> int | None:
    """The prediction horizon [periods] ``make`` gives agent ``name`` on ``task`` unless told otherwise:
    ``default_horizon_s`` at the task's dt, at least one period; None if it has no horizon."""
    seconds = default_horizon_s(name, task.plant)
    return None if seconds is None else max(1, round(seconds / task.dt))


def horizon_at(name: str, seconds: float, dt: float) -> dict[str, Any]:
    """Options that give agent ``name`` a prediction horizon of ``seconds`` at the control period ``dt``.

    Raises:
        ValueError: if the agent has no horizon, or ``seconds`` is not a whole number (>= 1) of periods.
    """
    if default_horizon(name) is None:
        raise ValueError(f"agent {name!r} has no prediction horizon; the horizon applies to {list(horizon_agents())}")
    if (
        not isinstance(seconds, (int, float))
        or isinstance(seconds, bool)
        or not seconds > 0
        or not seconds < float("inf")
    ):
        raise ValueError(f"a horizon is a number of seconds > 0, got {seconds!r}")
    n = round(seconds / dt)
    if seconds < dt * (1 - 1e-6):
        raise ValueError(
            f"a horizon of {seconds:g} s is shorter than one control period (dt = {dt:g} s); valid: "
            f"whole multiples of dt, at least {dt:g} s"
        )
    if abs(n * dt - seconds) > 1e-6 * max(dt, seconds):
        lower, upper = max(1, math.floor(seconds / dt)) * dt, max(1, math.ceil(seconds / dt)) * dt
        raise ValueError(
            f"a horizon of {seconds:g} s is not a whole number (>= 1) of control periods dt = {dt:g} s; "
            f"valid: multiples of dt, e.g. {lower:g} or {upper:g}"
        )
    return {HORIZON_OPTION: int(n)}


def task_of(env: gym.Env | TrackingTask) -> TrackingTask:
    """The task description of an nmpc_gym env (wrapped or not), or the task itself."""
    if isinstance(env, TrackingTask):
        return env
    task = getattr(getattr(env, "unwrapped", None), "task", None)
    if not isinstance(task, TrackingTask):
        raise ValueError(f"expected an nmpc_gym env or TrackingTask, got {env!r}")
    return task


def _identified(
    result: Any, name: str, task: TrackingTask, entry: Any, model_params: Any, dead_zone: Any, options: dict[str, Any]
) -> tuple[Any, Any, dict[str, Any]]:
    """``make``'s (model_params, dead_zone, options) from an identification (see ``make``)."""
    from nmpc_gym.identification import IdentificationResult, load

    if isinstance(result, (str, Path)):
        result = load(result, task.plant)
    if not isinstance(result, IdentificationResult):
        raise ValueError(f"identified takes an IdentificationResult or the path of its JSON, got {result!r}")
    if model_params is not None or dead_zone is not None:
        raise ValueError("give identified= or model_params= / dead_zone=, not both")
    if result.plant and result.plant != task.plant.name:
        raise ValueError(
            f"identified is a model of the {result.plant!r} plant; this env's plant is {task.plant.name!r}"
        )
    if not entry.model_based:
        return None, result.dead_zone, options
    if "delay_compensation" not in options and "observer" not in options:
        options = {**options, "delay_compensation": float(result.delay)}
    return result.params, result.dead_zone, options


def dead_zone_band(value: Any, task: TrackingTask, agent: str) -> np.ndarray:
    """Validate ``make``'s ``dead_zone``: one value or one per input, each in [0, the input's limit)."""
    try:
        band = np.broadcast_to(np.asarray(value, dtype=np.float64), (task.nu,)).copy()
    except (TypeError, ValueError):
        raise ValueError(
            f"dead_zone takes one number or {task.nu} (one per input) [input units], got {value!r}"
        ) from None
    if not (np.isfinite(band).all() and (band >= 0).all() and (band < task.u_max).all()):
        raise ValueError(
            f"dead_zone of agent {agent!r} must be >= 0 and below the input limits {task.u_max.tolist()}, got {value!r}"
        )
    return band


OFFSET_FREE_AGENTS = ("nmpc", "snmpc", "gnmpc", "nlmpc", "rti")  # their predictions include the disturbance d


def attach_observer(agent: AgentBase, model: Any, task: TrackingTask, cfg: Any) -> None:
    """Give a model-based agent the state estimator / delay compensation of its config's ``observer``
    (``EstimatorTuning``), on its own prediction model, resolved for the task's declared sensing (``estimator="auto"``:
    nothing on exact sensing, the observed state unchanged; ``agent.observer_tuning`` records what was chosen)."""
    tuning = getattr(cfg, "observer", None)
    assert isinstance(tuning, EstimatorTuning)  # every model-based config composes one
    tuning = tuning.resolve(task, agent.name)
    agent.observer_tuning = tuning
    if tuning.estimator == "offset_free" and agent.name not in OFFSET_FREE_AGENTS:
        raise ValueError(
            f"estimator='offset_free' replaces the input-disturbance estimate of the agent's predictions; agent "
            f"{agent.name!r} has none (valid: {list(OFFSET_FREE_AGENTS)}; 'kalman' for the others)"
        )
    if tuning.active:
        agent.observer = Observer(model, task, tuning)
        if tuning.estimator == "offset_free":  # one source of d: the filter's
            agent.correction.estimate = FilterDisturbance(model, agent.observer)  # type: ignore[attr-defined]


def make(
    name: str,
    env: gym.Env | TrackingTask,
    *,
    model_params: PlantParams | None = None,
    dead_zone: Any = None,
    identified: Any = None,
    **options: Any,
) -> AgentBase:
    """Build an agent for an env, compiled and warmed up (no ``act`` ever compiles).

    Args:
        name: one of ``AGENT_NAMES``.
        env: an nmpc_gym env (or its ``TrackingTask``).
        model_params: params of the agent's prediction model (default: the task's nominal params,
            ``task.params``; never an episode's drawn ones), e.g. an identified model
            (``nmpc_gym.identification``).
        dead_zone: the actuator dead zone the agent inverts [input units], one value or one per input (>= 0,
            below the input limit): the command is the law's input plus the band in its direction
            (``agents.base.dead_zone_inverse``); None (default): no inversion. An identified rig's
            ``dead_zone``.
        identified: a rig's identification (``nmpc_gym.identification.IdentificationResult``, or the JSON path
            ``nmpc-gym-identify`` wrote): the lab workflow in one keyword. The model-based agents predict with its
            ``params`` and compensate its measured ``delay`` (unless ``delay_compensation`` is given); every
            agent inverts its ``dead_zone``. Not together with ``model_params`` or ``dead_zone``.
        **options: the agent's options (``options_of(name)``): the fields of its config class (``NMPCConfig``,
            ``SnMPCConfig``, ``PIDnMPCConfig``, ``PIDConfig``, ``DMCConfig``, ``GNMPCConfig``, ``NLMPCConfig``,
            ``RTIConfig``) and of the tunings they compose, e.g. ``horizon=30``; ``model_path`` for the RL agents.
            The prediction horizon defaults to the plant's (``plant_horizon``: ``default_horizon_s`` in periods
            of the env's dt) unless ``horizon`` or the tuning holding it is given.

    Raises:
        ValueError: for an unknown name or option, or invalid values.
    """
    entry = _entry(name)
    task = task_of(env)
    if identified is not None:
        model_params, dead_zone, options = _identified(identified, name, task, entry, model_params, dead_zone, options)
    if model_params is not None and not entry.model_based:
        raise ValueError(
            f"agent {name!r} has no prediction model; model_params applies to "
            f"{[n for n in AGENT_NAMES if is_model_based(n)]}"
        )
    if model_params is not None and type(model_params) is not task.plant.params_type:
        raise ValueError(f"model_params must be a {task.plant.params_type.__name__}, got {type(model_params).__name__}")
    if name == "zero" and options:
        raise ValueError(f"unknown option(s) {sorted(options)} for agent 'zero'; it takes none")
    horizon = plant_horizon(name, task)
    if horizon is not None and entry.config is not None and not sets_option(entry.config, options, HORIZON_OPTION):
        options = {**options, HORIZON_OPTION: horizon}
    cfg = build_config(entry.config, options, name) if entry.config is not None else None
    with compile_notice(name, task.plant.name):
        if name in RL_AGENTS:
            agent = _make_rl(name, env, task, options)
        elif name == "zero":
            agent = ZeroAgent(task)
        elif name == "pid":
            assert isinstance(cfg, PIDConfig)
            agent = PIDAgent(task, cfg)
        else:
            assert entry.build is not None  # every model-based entry has a builder
            model = task.make_model(model_params, getattr(cfg, "substeps", None))  # None: the task's
            model.warm_up()
            agent = entry.build(model, task, cfg)
            attach_observer(agent, model, task, cfg)
        if dead_zone is not None:
            agent.dead_zone = dead_zone_band(dead_zone, task, name)
        agent.warm_up()
    return agent


def _make_rl(name: str, env: gym.Env | TrackingTask, task: TrackingTask, options: dict[str, Any]) -> AgentBase:
    from agents.rl import RLAgent  # torch/SB3 only when asked for
    from agents.rl.policy import read_metadata

    unknown = sorted(set(options) - {"model_path"})
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for agent {name!r}; valid options: ['model_path']")
    env_id = getattr(getattr(getattr(env, "unwrapped", None), "spec", None), "id", None) or getattr(
        getattr(env, "spec", None), "id", None
    )
    if env_id is None:
        raise ValueError(f"agent {name!r} needs an env made with gym.make (to find its model), got {env!r}")
    # a rig id runs its ideal env's task: by default the model trained there (an agent never sees the rig); a
    # model_path may name one trained on the rig id itself (domain randomisation over the rig's effects)
    model_path = options.get("model_path")
    if env_id in nmpc_gym.IDEAL_OF:
        path = None if model_path is None else Path(model_path)
        if path is None or not path.with_suffix(".json").is_file() or read_metadata(path).get("env_id") != env_id:
            env_id = nmpc_gym.IDEAL_OF[env_id]
    return RLAgent(task, name, env_id, model_path)


__all__ = [
    "AGENT_NAMES",
    "AgentBase",
    "NonlinearDMC",
    "default_horizon",
    "default_horizon_s",
    "horizon_agents",
    "horizon_at",
    "horizon_options",
    "is_learned",
    "is_model_based",
    "make",
    "options_of",
    "plant_horizon",
    "task_of",
]

"""From a variant to what an episode runs on: the env (true plant, noise, delay, dt, reference) and the
agent's prediction-model params."""

from __future__ import annotations

import dataclasses

import importlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.evaluation.spec import EvalConfig, Variant, latency_conditions


def tracking_env(env_id: str, **kwargs: Any) -> TrackingEnv:
    """``gym.make(env_id).unwrapped``, checked to be an nmpc_gym tracking env."""
    try:
        env = gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"unknown env {env_id!r} ({exc}); register it first (nmpc_gym.register_plant_env)") from None
    if not isinstance(env.unwrapped, TrackingEnv):
        raise ValueError(f"{env_id!r} is not an nmpc_gym tracking env ({type(env.unwrapped).__name__})")
    return env.unwrapped


def is_callable_reference(reference: str) -> bool:
    """A reference written as ``"module:function"`` (a callable r(t) found by import), not a family name."""
    return ":" in reference


def resolve_reference(reference: str) -> str | Callable[[float], Any]:
    """A reference name as the env takes it: family names as they are, ``"module:function"`` imported.

    Raises:
        ValueError: the module or the function does not exist, or is not callable.
    """
    if not is_callable_reference(reference):
        return reference
    module, _, qualname = reference.partition(":")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(
            f"reference {reference!r} is neither a reference name nor an importable 'module:function' ({exc})"
        ) from None
    if not callable(obj):
        raise ValueError(f"reference {reference!r} names {type(obj).__name__}, not a callable r(t)")
    return obj


def make_env(env_id: str, reference: str, variant: Variant, config: EvalConfig) -> gym.Env:
    """The env one episode of ``variant`` runs on (``gym.make`` with the variant's conditions)."""
    kwargs: dict[str, Any] = {
        "reference": resolve_reference(reference),
        "input_disturbance": variant.input_disturbance,
        "measurement_noise": variant.measurement_noise,
        "latency": latency_conditions(variant, config)[0],
    }
    if config.duration is not None:
        kwargs["duration"] = config.duration
    if variant.plant_factors:  # the true plant changes, the task (what agents build models from) stays nominal
        plant = tracking_env(env_id).plant
        kwargs["randomize"] = {
            plant.mismatch_field if name is None else name: (float(f), float(f)) for name, f in variant.plant_factors
        }
    if variant.dt is not None:  # preview constant in seconds, integration sub-steps no longer than the env's
        nominal = tracking_env(env_id)
        dt = float(variant.dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a number > 0 (seconds), got {variant.dt!r}")
        kwargs.update(
            dt=dt,
            preview=max(1, round(nominal.task.preview * nominal.dt / dt)),
            substeps=max(1, int(np.ceil(nominal.task.substeps * dt / nominal.dt - 1e-9))),
        )
    if variant.preview is not None:
        kwargs["preview"] = int(variant.preview)
    clash = sorted(k for k, _ in variant.env_options if k in kwargs)
    if clash:
        raise ValueError(
            f"env_options {clash} of {variant.name!r} repeat keywords set by the variant's fields or the "
            "run (reference, duration, dt, preview, input_disturbance, measurement_noise, plant_factors, latency)"
        )
    kwargs.update(dict(variant.env_options))
    return gym.make(env_id, **kwargs)


def model_params(env: gym.Env, variant: Variant) -> Any:
    """The agent's model params: the nominal plant's (the task's) with ``variant.model_values`` set and
    ``variant.mismatch_field`` scaled by ``variant.mismatch``; None (the task's own) for a perfect model."""
    if variant.mismatch == 1.0 and not variant.model_values:
        return None
    u: Any = env.unwrapped  # a TrackingEnv
    params = u.task.params
    if variant.model_values:
        fields = u.plant.params_type.field_names()
        unknown = [k for k, _ in variant.model_values if k not in fields]
        if unknown:
            raise ValueError(
                f"model_values of {variant.name!r}: unknown {u.plant.params_type.__name__} fields {unknown}; valid: "
                f"{list(fields)}"
            )
        params = dataclasses.replace(params, **dict(variant.model_values))
    if variant.mismatch == 1.0:
        return params
    return u.plant.scaled_params(params, variant.mismatch, variant.mismatch_field)

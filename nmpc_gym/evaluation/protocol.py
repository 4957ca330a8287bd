"""The Agent protocol every controller satisfies (structurally), MPC and RL alike."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Agent(Protocol):
    """A policy acting on nmpc_gym observations.

    ``reset`` starts an episode; ``act`` maps one observation to one action in physical units;
    ``predict`` is Stable-Baselines3's signature, so ``evaluate_policy`` accepts any agent;
    ``last_info`` describes the last ``act``: at least ``compute_time`` [s] and ``fallback``
    (``None`` or the reason a safe fallback action was used).
    """

    last_info: dict[str, Any]

    def reset(self, *, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...

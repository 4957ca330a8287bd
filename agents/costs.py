"""The tracking costs the horizon-optimising agents share ("nlmpc", "rti", "gnmpc"), without CasADi.

Two costs over the horizon of N samples (see ``agents.nlmpc``): ``"tracking"``, the task's output weights and
a move-rate weight ``du_weight`` (default ``DU_WEIGHT_FACTOR`` x the task's input weights), and ``"task"``,
exactly the env's stage cost. Both need the reference over the whole horizon (``require_preview``).
"""

from __future__ import annotations

import numpy as np

from nmpc_gym import validation
from nmpc_gym.task import TrackingTask

COSTS = ("tracking", "task")
DU_WEIGHT_FACTOR = 0.01  # default move-rate weight of the tracking cost, relative to the task's input weights


def check_du_weight(du_weight: object, cost: str) -> None:
    """du_weight is a number >= 0 or one per input, and belongs to the tracking cost only."""
    if du_weight is None:
        return
    if cost != "tracking":
        raise ValueError(
            f"du_weight={du_weight!r} weights the tracking cost's move rate; cost={cost!r} has none "
            "(it uses the task's input weights)"
        )
    weights = validation.real_array("du_weight", du_weight)
    if weights.ndim > 1 or np.any(weights < 0):
        raise ValueError(f"du_weight must be a number >= 0 or one per input, got {du_weight!r}")


def require_preview(task: TrackingTask, horizon: int, name: str) -> None:
    """Refuse an env whose reference preview does not cover the horizon, saying which preview to pass."""
    if task.preview < horizon:
        raise ValueError(
            f"{name} needs the reference over its horizon: preview = {task.preview} < horizon = "
            f"{horizon}; make the env with gym.make(..., preview={horizon}) or more, or pass horizon <= "
            f"{task.preview}"
        )

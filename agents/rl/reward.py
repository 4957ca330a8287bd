"""The training reward and the policy's action -> input mapping: one definition each, used by the single
training env (``training.RLEnvWrapper``), the native training batch (``vec_env.RLVecEnv``) and, for the
mapping, the acting adapter (``policy.RLAgent``).

The reward is computed from the env's stage cost (``Q (y - r)^2 + R u^2``) per stream:

- ``kind="rate"`` trains on ``Q (y - r)^2 + rate_weight R (u - u_prev)^2`` instead: the env's input penalty
  makes a steady offset optimal where holding the output needs torque (the arm against gravity: about 9 % of
  its step), the rate penalty (as the MPC agents' move suppression) does not;
- with ``cost_clip`` the reward is ``-min(cost, cost_clip)``: early in training the arm and the pendulum spin
  and their costs reach thousands per step, which wrecks the critic; below the clip (the whole region near
  the reference) the objective is unchanged;
- with ``tolerance = (start, end)`` the bonus ``TOLERANCE_BONUS * exp(-|e / (width * error_scale)|^2)`` on
  the tracking error e after the step is added, its width annealed geometrically from ``start`` to ``end``
  over ``anneal_steps`` env steps (counted by the env itself, one per stream and step): a reward sharp near
  zero error, which the clipped quadratic cost (flat there) is not.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nmpc_gym import validation

REWARDS = ("env", "rate")  # the training reward: the env's stage cost, or with the input rate penalised instead
RATE_WEIGHT = 10.0  # "rate": the weight on (u - u_prev)^2, times the env's input weights
TRAIN_COST_CLIP = 10.0  # training reward = -min(stage cost, this): a bounded critic target
TOLERANCE_BONUS = 1.0  # the tolerance reward's peak, in the clipped cost's units


def check_tolerance(tolerance: Any) -> tuple[float, float] | None:
    """``tolerance`` as (start, end), two widths > 0 (in units of the plant's error scale), or None."""
    if tolerance is None:
        return None
    if (
        not isinstance(tolerance, (tuple, list))
        or len(tolerance) != 2
        or not all(isinstance(t, (int, float)) and not isinstance(t, bool) and 0 < t < np.inf for t in tolerance)
    ):
        raise ValueError(f"tolerance must be (start, end), two widths > 0, got {tolerance!r}")
    return (tolerance[0], tolerance[1])


@dataclass(frozen=True)
class TrainingReward:
    """The training reward of a batch of streams (see the module docstring).

    Attributes:
        kind: "env" (the env's stage cost) or "rate" (the input rate penalised instead of the input size).
        rate_weight: the input-rate weight of ``kind="rate"``.
        cost_clip: the reward is ``-min(cost, cost_clip)``; None: unclipped.
        tolerance: (start, end) widths of the tolerance bonus; None: no bonus.
        anneal_steps: the env steps over which the tolerance width goes from start to end (needed with
            ``tolerance``).
        error_scale: the plant's error scale (``Plant.rl_error_scale``; needed with ``tolerance``).
    """

    kind: str = "env"
    rate_weight: float = RATE_WEIGHT
    cost_clip: float | None = None
    tolerance: tuple[float, float] | None = None
    anneal_steps: int | None = None
    error_scale: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in REWARDS:
            raise ValueError(f"unknown training reward {self.kind!r}; valid: {list(REWARDS)}")
        validation.real("rate_weight", self.rate_weight, positive=True)
        if self.cost_clip is not None:
            validation.real("cost_clip", self.cost_clip, positive=True)
        check_tolerance(self.tolerance)
        if self.tolerance is not None:
            validation.integer("anneal_steps", self.anneal_steps, minimum=1)
            validation.real("error_scale", self.error_scale, positive=True)

    def width(self, t: int) -> float | None:
        """The tolerance width after ``t`` env steps: start x (end / start)^min(t / anneal_steps, 1)."""
        if self.tolerance is None:
            return None
        start, end = self.tolerance
        return start * (end / start) ** min(t / self.anneal_steps, 1.0)  # type: ignore[operator]

    def __call__(
        self,
        cost: np.ndarray,
        u: np.ndarray,
        u_prev: np.ndarray,
        input_weights: np.ndarray,
        error: np.ndarray | None = None,
        t: int = 0,
    ) -> np.ndarray:
        """The rewards (b,) of b streams from their stage costs (b,), inputs u and previous inputs u_prev
        (b, nu), and (with ``tolerance``) their tracking errors after the step (b, ny) after ``t`` env steps.
        """
        w = input_weights
        if self.kind == "rate":  # the input-rate penalty of the MPC agents instead of the input-size one
            cost = cost - np.sum(w * u**2, axis=1) + self.rate_weight * np.sum(w * (u - u_prev) ** 2, axis=1)
        reward = -cost if self.cost_clip is None else -np.minimum(cost, self.cost_clip)
        if self.tolerance is not None:
            if error is None:
                raise ValueError("the tolerance bonus needs the tracking errors after the step")
            width = self.width(t) * self.error_scale  # type: ignore[operator]
            reward = reward + TOLERANCE_BONUS * np.exp(-np.sum((error / width) ** 2, axis=1))
        return reward


def policy_inputs(actions: np.ndarray, u_max: np.ndarray, residual: Any, X: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """The inputs (b, nu) for the policy's actions (b, nu) in [-1, 1]: ``actions x u_max``, or with
    ``residual`` (``residual.ResidualStreams`` of the b streams) the bounded correction of its base
    controller at the states X (b, nx) and current references R0 (b, ny)."""
    if residual is None:
        return actions * u_max
    return residual.inputs(X, R0, actions)

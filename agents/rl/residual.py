"""Residual RL: the policy adds a bounded correction to a base controller's input.

``u = clip(u_base + scale * a * u_max, -u_max, u_max)`` with the policy's action ``a`` in [-1, 1] and
``u_base`` the base controller's input for the same observation. The base is the PID baseline (``agents.pid``,
the plant's default gains), one per episode stream (a batch of n streams advances its n PIDs in one compiled
call); training (``RLVecEnv``, ``RLEnvWrapper``) and acting (``RLAgent``) use this one class, so the policy acts
on the base it was trained with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nmpc_gym import validation
from nmpc_gym.task import TrackingTask

RESIDUAL_BASES = ("pid",)


@dataclass(frozen=True)
class Residual:
    """The residual spec (saved with a model).

    Attributes:
        base: the base controller ("pid": the PID baseline with the plant's default gains).
        scale: the bound of the correction, as a fraction of the input limits.
    """

    base: str = "pid"
    scale: float = 0.3

    def __post_init__(self) -> None:
        if self.base not in RESIDUAL_BASES:
            raise ValueError(f"unknown residual base {self.base!r}; valid: {list(RESIDUAL_BASES)}")
        validation.real("scale", self.scale, positive=True)
        if self.scale > 2.0:
            raise ValueError(f"the residual scale is a fraction of the input limits in (0, 2], got {self.scale!r}")

    @classmethod
    def from_json(cls, data: dict[str, Any] | None) -> Residual | None:
        return None if data is None else cls(**data)

    def streams(self, task: TrackingTask, n: int = 1) -> ResidualStreams:
        return ResidualStreams(self, task, n)


class ResidualStreams:
    """The base controllers of ``n`` episode streams: ``inputs(X, R0, A)`` gives the inputs for the states
    X (b, nx), the current references R0 (b, ny) and the policy actions A (b, nu) of the streams ``rows``
    (and advances their PIDs, all in one compiled call over an (n, nu) array of integrals); ``reset(rows)``
    starts new episodes."""

    def __init__(self, spec: Residual, task: TrackingTask, n: int = 1) -> None:
        from agents.pid import PID, PIDGains

        self.spec, self.u_max = spec, task.u_max
        self.pid = PID(task, PIDGains())  # the gains and the compiled law; each stream's integral is a row below
        self.integrals = np.zeros((validation.integer("n", n, minimum=1), task.nu))
        self._all = np.arange(n)

    def reset(self, rows: Any = None) -> None:
        self.integrals[self._all if rows is None else self._all[rows]] = 0.0

    def inputs(self, X: np.ndarray, R0: np.ndarray, A: np.ndarray, rows: Any = None) -> np.ndarray:
        idx = self._all if rows is None else self._all[rows]
        base = self.pid.batch(np.ascontiguousarray(X), np.ascontiguousarray(R0), idx, self.integrals)
        return np.clip(base + self.spec.scale * A * self.u_max, -self.u_max, self.u_max)

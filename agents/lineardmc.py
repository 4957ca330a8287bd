"""Linear DMC: the fixed-model DMC core (Eq. 4 bookkeeping) acting on the plant input directly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.base import AgentBase
from agents.dmc_core import DMCTuning, FixedModelDMC, fd_step_responses
from agents.observer import EstimatorTuning
from nmpc_gym import validation
from nmpc_gym.dynamics import Model
from nmpc_gym.task import TrackingTask


def operating_state(task: TrackingTask) -> np.ndarray:
    """The plant at rest at the operating point (``task.operating_point``)."""
    return task.plant.rest_state(task.operating_point)


@dataclass(frozen=True)
class DMCConfig:
    """Options of "dmc" (linear DMC: fixed model from an open-loop step test at the operating point).

    Attributes:
        tuning: horizon, control_horizon, lam, lam_rel, use_preview (``DMCTuning``).
        model_horizon: length of the step-response model [samples].
        delta: size of the open-loop test step (input units).
        observer: estimator, delay_compensation, position_noise, process_noise (``EstimatorTuning``).
    """

    tuning: DMCTuning = DMCTuning()
    model_horizon: int = 400
    delta: float = 1e-3
    observer: EstimatorTuning = EstimatorTuning()

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.integer("model_horizon", self.model_horizon, minimum=1)
        validation.real("delta", self.delta, positive=True)


def open_loop_step_model(model: Model, task: TrackingTask, P: int, delta: float) -> np.ndarray:
    """a (P + 1, ny, nu): normalized open-loop step responses at the operating point (a[0] = 0)."""
    x0 = operating_state(task)
    u0 = model.static_input(x0[task.output_index])
    U = np.vstack([u0, u0 + delta * np.eye(task.nu)])
    a = np.zeros((P + 1, task.ny, task.nu))
    a[1:] = fd_step_responses(model.rollout_outputs(x0, U, P), delta)
    return a


class LinearDMC(AgentBase):
    """Linear DMC baseline."""

    name = "dmc"

    def __init__(self, model: Model, task: TrackingTask, cfg: DMCConfig) -> None:
        super().__init__(task)
        a = open_loop_step_model(model, task, cfg.model_horizon, cfg.delta)
        self.core = FixedModelDMC(a, cfg.tuning, task.output_weights)

    def _reset(self) -> None:
        self.core.reset()

    _fallback = _reset

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        du = self.core.move(x[self.task.output_index], r_preview, self.u_prev, self.u_max)
        u = np.clip(self.u_prev + du, -self.u_max, self.u_max)
        self.core.apply(u - self.u_prev)
        return u

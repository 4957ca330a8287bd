"""PIDnMPC: the DMC core moves the setpoints of an inner PID loop (fixed closed-loop model, or
re-simulated from the current state every sample with ``adaptive=True``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.base import AgentBase, NumericalTrouble
from agents.correction import ModelCorrection
from agents.dmc_core import DMCTuning, FixedModelDMC, adaptive_move, fd_step_responses, targets
from agents.lineardmc import operating_state
from agents.pid import PID, PIDGains
from agents.qp import MOVE_TROUBLE, OK
from nmpc_gym import validation
from nmpc_gym.dynamics import Model
from nmpc_gym.task import TrackingTask


@dataclass(frozen=True)
class PIDnMPCConfig:
    """Options of "pidnmpc": linear DMC over the PID closed loop, manipulating the PID setpoints.

    Attributes:
        tuning: the outer DMC's horizon, control_horizon, lam, lam_rel, use_preview (dimensionless model).
        model_horizon: closed-loop step-response length [samples]; the loop must settle within it.
        delta: amplitude of the closed-loop setpoint step test (output units; the finite-difference test step,
            as nMPC's and linear DMC's ``delta``).
        adaptive: re-simulate the closed-loop step responses and free response from the current state
            every sample (nonlinear outer DMC, as nMPC) instead of the fixed model.
        pid: inner PID gains kp, ki, kd (None: the plant's defaults).
    """

    tuning: DMCTuning = DMCTuning(horizon=50, control_horizon=2, lam=0.3, lam_rel=0.0)
    model_horizon: int = 400
    delta: float = 0.05
    adaptive: bool = False
    pid: PIDGains = PIDGains()

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.integer("model_horizon", self.model_horizon, minimum=1)
        validation.real("delta", self.delta, positive=True)
        validation.boolean("adaptive", self.adaptive)


def closed_loop_step_model(model: Model, task: TrackingTask, pid: PID, P: int, delta: float) -> np.ndarray:
    """a (P + 1, ny, ny): normalized responses of the PID loop to setpoint steps at the operating point."""
    x0 = operating_state(task)
    y0 = x0[task.output_index]
    hold = model.static_input(y0)  # the integral starts at the value that holds the operating point
    integral0 = np.where(pid.ki > 0, hold / np.where(pid.ki > 0, pid.ki, 1.0), 0.0)
    V = y0[None, :] + np.vstack([np.zeros(task.ny), delta * np.eye(task.ny)])
    a = np.zeros((P + 1, task.ny, task.ny))
    a[1:] = fd_step_responses(model.closed_loop_rollouts(x0, integral0, V, P, pid.gains, pid.u_max), delta)
    return a


class PIDnMPC(AgentBase):
    """PIDnMPC: the DMC core moves the setpoints of an inner PID loop."""

    name = "pidnmpc"

    def __init__(self, model: Model, task: TrackingTask, cfg: PIDnMPCConfig) -> None:
        super().__init__(task)
        self.pid = PID(task, cfg.pid)
        a = closed_loop_step_model(model, task, self.pid, cfg.model_horizon, cfg.delta)
        if not np.isfinite(a).all():
            raise ValueError("the PID closed-loop step test diverged; choose other PID gains (kp, ki, kd)")
        # the loop should settle to unit DC gain within the model horizon (reconstruction section 5)
        self.settling_error = float(np.abs(a[-1] - np.eye(task.ny)).max())
        self.core = FixedModelDMC(a, cfg.tuning, task.output_weights)
        self.tuning = cfg.tuning
        self.model, self.delta, self.adaptive = model, cfg.delta, cfg.adaptive
        self.setpoint: np.ndarray | None = None
        self._no_limit = np.full(task.ny, np.inf)
        self._w = np.tile(task.output_weights, cfg.tuning.horizon)
        self.correction = ModelCorrection(model, task, 0.0)  # the adaptive mode's output bias phi only

    def _reset(self) -> None:
        self.core.reset()
        self.pid.reset()
        self.setpoint = None
        self.correction.reset()

    def _fallback(self) -> None:
        self.core.reset()
        self.correction.forget()

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        y_m = x[self.task.output_index]
        if self.setpoint is None:
            self.setpoint = y_m.copy()
        if self.adaptive:
            self.setpoint = self._adaptive_setpoint(x, r_preview)
        else:
            dv = self.core.move(y_m, r_preview, self.setpoint, self._no_limit)
            self.setpoint = self.setpoint + dv
            self.core.apply(dv)
        return self.pid(x, self.setpoint)

    def _adaptive_setpoint(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        """nMPC's adaptive move with the PID loop as the model and its setpoints as the inputs."""
        t, N = self.tuning, self.tuning.horizon
        V = self.setpoint[None, :] + np.vstack([np.zeros(self.task.ny), self.delta * np.eye(self.task.ny)])
        Y = self.model.closed_loop_rollouts(x, self.pid.integral, V, N, self.pid.gains, self.pid.u_max)
        _, phi = self.correction.update(x)
        v, y_next, status = adaptive_move(
            Y[0],
            fd_step_responses(Y, self.delta),
            targets(r_preview, N, t.use_preview),
            np.broadcast_to(phi, (N, phi.shape[0])),
            t.move_times,
            self._w,
            t.lam,
            t.lam_rel,
            self.setpoint,
            self._no_limit,
        )
        if status != OK:
            raise NumericalTrouble(MOVE_TROUBLE[status])
        self.correction.predict(x, v, y_next)
        return v

"""PIDnMPC: the DMC core moves the setpoints of an inner PID loop (fixed closed-loop model, or
re-simulated from the current state every sample with ``adaptive=True``).

The closed-loop rollouts are this module's compiled kernel (``closed_loop_rollouts``, a template compiled per
plant by ``nmpc_gym.dynamics.integrators.specialise``, on the dynamics' RK4 and ``agents.pid``'s PID law).
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import numpy as np

from agents.base import AgentBase, NumericalTrouble
from agents.correction import ModelCorrection
from agents.dmc_core import DMCTuning, FixedModelDMC, adaptive_move, fd_step_responses, targets
from agents.lineardmc import operating_state
from agents.pid import PID, PIDGains, pid_step
from agents.qp import MOVE_TROUBLE, OK
from agents.observer import EstimatorTuning
from nmpc_gym import validation
from nmpc_gym.dynamics import Model, PlantDefinition
from nmpc_gym.dynamics.integrators import rk4_inplace, specialise
from nmpc_gym.task import TrackingTask

KERNELS = ("closed_loop_rollouts",)  # templates compiled per plant (``kernels_for``)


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
        observer: estimator, delay_compensation, position_noise, process_noise (``EstimatorTuning``).
        setpoint_windup: let the outer DMC move a setpoint further while the inner PID's input is saturated in
            that direction. False (default): such a move is held (the cascade's anti-windup: the linear closed-loop
            model does not know the limits, and without it a reference beyond the actuators runs the setpoint
            away until the plant is lost). The adaptive mode re-simulates the saturating loop and needs no hold.
    """

    tuning: DMCTuning = DMCTuning(horizon=50, control_horizon=2, lam=0.3, lam_rel=0.0)
    model_horizon: int = 400
    delta: float = 0.05
    adaptive: bool = False
    pid: PIDGains = PIDGains()
    observer: EstimatorTuning = EstimatorTuning()
    setpoint_windup: bool = False

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.boolean("setpoint_windup", self.setpoint_windup)
        validation.integer("model_horizon", self.model_horizon, minimum=1)
        validation.real("delta", self.delta, positive=True)
        validation.boolean("adaptive", self.adaptive)


def closed_loop_rollouts(x0, integral0, V, p, h, nsub, nsteps, out, vel, kp, ki, kd, dt, u_max):
    """Outputs (B, nsteps, ny) of the plant under the PID loop from state x0 and PID integral integral0,
    with setpoint V[b] held in rollout b (the PID acts once per control period dt)."""
    B, ny = V.shape[0], out.shape[0]
    Y = np.empty((B, nsteps, ny))
    n = x0.shape[0]
    k1, k2, k3, k4, tmp, x = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for b in range(B):
        x[:] = x0
        integral = integral0.copy()
        for k in range(nsteps):
            u = pid_step(x, V[b], out, vel, kp, ki, kd, integral, dt, u_max)
            rk4_inplace(x, u, p, h, nsub, k1, k2, k3, k4, tmp)
            for j in range(ny):
                Y[b, k, j] = x[out[j]]
    return Y


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


def pid_loop_outputs(
    model: Model, pid: PID, x0: np.ndarray, integral0: np.ndarray, V: np.ndarray, nsteps: int
) -> np.ndarray:
    """Outputs (len(V), nsteps, ny) of the model under the PID loop ``pid`` (its gains and limits).

    The PID starts from ``integral0`` and tracks setpoint ``V[b]``, held, in rollout b (``closed_loop_rollouts``
    compiled for the model's plant).
    """
    kp, ki, kd = pid.gains
    return kernels_for(model.plant).closed_loop_rollouts(
        x0,
        integral0,
        V,
        model.p_array,
        model.rk4_step,
        model.substeps,
        nsteps,
        model.output_index,
        model.velocity_index,
        kp,
        ki,
        kd,
        model.dt,
        pid.u_max,
    )


def closed_loop_step_model(model: Model, task: TrackingTask, pid: PID, P: int, delta: float) -> np.ndarray:
    """a (P + 1, ny, ny): normalized responses of the PID loop to setpoint steps at the operating point."""
    x0 = operating_state(task)
    y0 = x0[task.output_index]
    hold = model.static_input(y0)  # the integral starts at the value that holds the operating point
    integral0 = np.where(pid.ki > 0, hold / np.where(pid.ki > 0, pid.ki, 1.0), 0.0)
    V = y0[None, :] + np.vstack([np.zeros(task.ny), delta * np.eye(task.ny)])
    a = np.zeros((P + 1, task.ny, task.ny))
    a[1:] = fd_step_responses(pid_loop_outputs(model, pid, x0, integral0, V, P), delta)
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
        self.setpoint_windup = cfg.setpoint_windup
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
            if not self.setpoint_windup:  # a larger setpoint asks the PID for a larger input (kp, ki > 0)
                saturated = np.abs(self.u_prev) >= self.u_max * (1.0 - 1e-12)
                dv = np.where(saturated & (dv * self.u_prev > 0.0), 0.0, dv)
            self.setpoint = self.setpoint + dv
            self.core.apply(dv)
        return self.pid(x, self.setpoint)

    def _adaptive_setpoint(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        """nMPC's adaptive move with the PID loop as the model and its setpoints as the inputs."""
        t, N = self.tuning, self.tuning.horizon
        V = self.setpoint[None, :] + np.vstack([np.zeros(self.task.ny), self.delta * np.eye(self.task.ny)])
        Y = pid_loop_outputs(self.model, self.pid, x, self.pid.integral, V, N)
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

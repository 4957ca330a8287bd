"""Fixed-model DMC (the linear baseline) and the PID loop, and PIDnMPC built from the two.

The fixed-model DMC keeps the prediction vector of Eq. 4: at each sample it is shifted one step
(last element held), corrected by phi = y_m - y_hat_1 (Eq. 5, added to all elements), and after the
move updated by a * du. With a step-response model longer than the episode plus the horizon this is
exact superposition for a linear plant, which the tests use to check nMPC == linear DMC.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.base import AgentBase, NumericalTrouble, per_channel, positive_float, positive_int
from agents.dmc import MOVE_TROUBLE, FixedMove, Horizons, adaptive_move, fd_step_responses, targets
from nmpc_gym.dynamics import Model, kernels
from nmpc_gym.envs.base import TrackingTask

# PID gains per plant (reconstruction section 7.3): (kp, ki, kd) per output channel
DEFAULT_PID_GAINS = {
    "PendulumParams": ((60.0,), (60.0,), (12.0,)),
    "VanDerPolParams": ((40.0,), (40.0,), (10.0,)),
    "ArmParams": ((200.0, 30.0), (200.0, 30.0), (30.0, 3.0)),
}


@dataclass(frozen=True)
class PIDConfig:
    """Options of "pid": one PID per output/input pair, derivative on measurement, anti-windup.

    Attributes:
        kp, ki, kd: gains per channel (a number or one per channel; None: the plant's defaults).
        use_preview: track r(t + dt) (the next sample) instead of r(t).
    """

    kp: float | tuple[float, ...] | None = None
    ki: float | tuple[float, ...] | None = None
    kd: float | tuple[float, ...] | None = None
    use_preview: bool = False


class PID:
    """Discrete PID on e = r - y, derivative on the measured velocity (no setpoint kick).

    Anti-windup by conditional integration: the integral is frozen while the output is saturated and
    the error would drive it further into saturation.
    """

    def __init__(self, task: TrackingTask, kp: np.ndarray, ki: np.ndarray, kd: np.ndarray) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.dt = task.dt
        self.u_max = task.u_max
        self.out = task.output_index
        self.vel = np.array(task.params.VELOCITY_INDEX)
        self.integral = np.zeros(task.nu)

    def reset(self, integral: np.ndarray | None = None) -> None:
        self.integral = np.zeros_like(self.integral) if integral is None else integral.copy()

    def __call__(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        return _pid_step(x, r, self.out, self.vel, self.kp, self.ki, self.kd, self.integral, self.dt, self.u_max)


@njit(cache=True)
def _pid_step(x, r, out, vel, kp, ki, kd, integral, dt, u_max):
    """One PID update per channel; updates ``integral`` in place (conditional integration)."""
    n = out.shape[0]
    u = np.empty(n)
    for i in range(n):
        e = r[i] - x[out[i]]
        I = integral[i] + e * dt
        v = kp[i] * e + ki[i] * I - kd[i] * x[vel[i]]
        ui = min(max(v, -u_max[i]), u_max[i])
        if ui == v or e * v < 0.0:  # integrate unless saturated with the error pushing further out
            integral[i] = I
        u[i] = ui
    return u


@njit(cache=True)
def closed_loop_rollouts(kind, x0, integral0, V, p, h, nsub, nsteps, out, vel, kp, ki, kd, dt, u_max):
    """Outputs (B, nsteps, ny) of the PID loop from state x0 and PID integral integral0, setpoint V[b] held."""
    B, ny = V.shape[0], out.shape[0]
    Y = np.empty((B, nsteps, ny))
    for b in range(B):
        x = x0.copy()
        integral = integral0.copy()
        for k in range(nsteps):
            x = kernels.rk4(kind, x, _pid_step(x, V[b], out, vel, kp, ki, kd, integral, dt, u_max), p, h, nsub)
            for j in range(ny):
                Y[b, k, j] = x[out[j]]
    return Y


@njit(cache=True)
def _shift_and_correct(pred, y_m):
    """Eq. 4's shift (last sample held) then Eq. 5's correction phi = y_m - pred[0] on every sample."""
    P, ny = pred.shape
    for i in range(P - 1):
        for j in range(ny):
            pred[i, j] = pred[i + 1, j]
    for j in range(ny):
        phi = y_m[j] - pred[0, j]
        for i in range(P):
            pred[i, j] += phi


@njit(cache=True)
def _add_move(pred, a, dv):
    """pred += a @ dv for a (P, ny, nv): the effect of the move actually made (Eq. 4)."""
    P, ny, nv = a.shape
    for i in range(P):
        for j in range(ny):
            acc = 0.0
            for k in range(nv):
                acc += a[i, j, k] * dv[k]
            pred[i, j] += acc


def pid_gains(task: TrackingTask, cfg: PIDConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    defaults = DEFAULT_PID_GAINS[type(task.params).__name__]
    given = (cfg.kp, cfg.ki, cfg.kd)
    return tuple(per_channel(n, d if g is None else g, task.nu)  # type: ignore[return-value]
                 for n, g, d in zip(("kp", "ki", "kd"), given, defaults, strict=True))


class PIDAgent(AgentBase):
    """The PID baseline."""

    name = "pid"

    def __init__(self, task: TrackingTask, cfg: PIDConfig) -> None:
        super().__init__(task)
        self.pid = PID(task, *pid_gains(task, cfg))
        self.row = 1 if cfg.use_preview and task.preview > 0 else 0

    def _reset(self) -> None:
        self.pid.reset()

    def _control(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        return self.pid(x, R[self.row])


class FixedModelDMC:
    """Classic DMC over a fixed step-response model a (P, ny, nv), a[0] = 0, with Eq. 4 bookkeeping."""

    def __init__(self, a: np.ndarray, horizons: Horizons, w: np.ndarray, use_preview: bool) -> None:
        P = a.shape[0]
        if P <= horizons.N:
            raise ValueError(f"model_horizon ({P - 1}) must exceed the prediction horizon N = {horizons.N}")
        self.a = np.ascontiguousarray(a)
        self.h = horizons
        self.use_preview = use_preview
        self.law = FixedMove(a[1:horizons.N + 1], horizons.n_u, np.tile(w, horizons.N),
                             horizons.lam_abs, horizons.lam_rel)
        self.pred: np.ndarray | None = None

    def reset(self) -> None:
        self.pred = None

    def move(self, y_m: np.ndarray, R: np.ndarray, v_prev: np.ndarray, v_max: np.ndarray) -> np.ndarray:
        """Shift, correct (Eq. 5) and return the first move for measured output y_m.

        The manipulated variables v stay within +-v_max over the control horizon.
        """
        if self.pred is None:
            self.pred = np.tile(y_m, (self.a.shape[0], 1))  # at rest at the measured output
        else:
            _shift_and_correct(self.pred, y_m)
        E = (targets(R, self.h.N, self.use_preview) - self.pred[1:self.h.N + 1]).reshape(-1)
        return self.law.first_move(E, v_prev, v_max)

    def apply(self, dv: np.ndarray) -> None:
        """Add the effect of the move actually made (Eq. 4)."""
        _add_move(self.pred, self.a, dv)


def operating_state(task: TrackingTask) -> np.ndarray:
    """The operating point at rest: outputs at task.operating_point, velocities zero."""
    x = np.zeros(task.nx)
    x[task.output_index] = task.operating_point
    return x


@dataclass(frozen=True)
class DMCConfig:
    """Options of "dmc" (linear DMC: fixed model from a step test at the operating point).

    Attributes:
        horizon, control_horizon, lam, lam_rel, use_preview: as for nMPC.
        model_horizon: length of the step-response model [samples].
        delta: size of the open-loop test step (input units).
    """

    horizon: int = 20
    control_horizon: int = 2
    lam: float = 0.0
    lam_rel: float = 0.01
    model_horizon: int = 400
    delta: float = 1e-3
    use_preview: bool = True


def open_loop_step_model(model: Model, task: TrackingTask, P: int, delta: float) -> np.ndarray:
    """a (P + 1, ny, nu): normalized open-loop step responses at the operating point (a[0] = 0)."""
    x0 = operating_state(task)
    u0 = model.static_input(x0[task.output_index])
    U = np.vstack([u0, u0 + delta * np.eye(task.nu)])
    a = np.zeros((P + 1, task.ny, task.nu))
    a[1:] = fd_step_responses(model.rollout_outputs(x0, U, P), delta)
    return a


class LinearDMC(AgentBase):
    """Linear DMC baseline: the fixed-model core acting on the plant input directly."""

    name = "dmc"

    def __init__(self, model: Model, task: TrackingTask, cfg: DMCConfig) -> None:
        super().__init__(task)
        P = positive_int("model_horizon", cfg.model_horizon)
        a = open_loop_step_model(model, task, P, positive_float("delta", cfg.delta))
        self.core = FixedModelDMC(a, Horizons(cfg.horizon, cfg.control_horizon, cfg.lam, cfg.lam_rel),
                                  task.output_weights, cfg.use_preview)

    def _reset(self) -> None:
        self.core.reset()

    _fallback = _reset

    def _control(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        du = self.core.move(x[self.task.output_index], R, self.u_prev, self.u_max)
        u = np.clip(self.u_prev + du, -self.u_max, self.u_max)
        self.core.apply(u - self.u_prev)
        return u


@dataclass(frozen=True)
class PIDnMPCConfig:
    """Options of "pidnmpc": linear DMC over the PID closed loop, manipulating the PID setpoints.

    Attributes:
        horizon, control_horizon, lam, lam_rel, use_preview: of the outer DMC (dimensionless model).
        model_horizon: closed-loop step-response length [samples]; the loop must settle within it.
        step: amplitude of the closed-loop setpoint step test (output units).
        adaptive: re-simulate the closed-loop step responses and free response from the current state
            every sample (nonlinear outer DMC, as nMPC) instead of the fixed model.
        kp, ki, kd: inner PID gains (None: the plant's defaults).
    """

    horizon: int = 50
    control_horizon: int = 2
    lam: float = 0.3
    lam_rel: float = 0.0
    model_horizon: int = 400
    step: float = 0.05
    use_preview: bool = True
    adaptive: bool = False
    kp: float | tuple[float, ...] | None = None
    ki: float | tuple[float, ...] | None = None
    kd: float | tuple[float, ...] | None = None


def closed_loop_step_model(model: Model, task: TrackingTask, pid: PID, P: int, step: float) -> np.ndarray:
    """a (P + 1, ny, ny): normalized responses of the PID loop to setpoint steps at the operating point."""
    x0 = operating_state(task)
    y0 = x0[task.output_index]
    hold = model.static_input(y0)  # the integral starts at the value that holds the operating point
    integral0 = np.where(pid.ki > 0, hold / np.where(pid.ki > 0, pid.ki, 1.0), 0.0)
    V = y0[None, :] + np.vstack([np.zeros(task.ny), step * np.eye(task.ny)])
    Y = closed_loop_rollouts(model.kind, x0, integral0, V, model.p_array, model.h, model.substeps, P, pid.out,
                             pid.vel, pid.kp, pid.ki, pid.kd, pid.dt, pid.u_max)
    a = np.zeros((P + 1, task.ny, task.ny))
    a[1:] = fd_step_responses(Y, step)
    return a


class PIDnMPC(AgentBase):
    """PIDnMPC: the fixed-model DMC core moves the setpoints of an inner PID loop."""

    name = "pidnmpc"

    def __init__(self, model: Model, task: TrackingTask, cfg: PIDnMPCConfig) -> None:
        super().__init__(task)
        P = positive_int("model_horizon", cfg.model_horizon)
        self.pid = PID(task, *pid_gains(task, PIDConfig(cfg.kp, cfg.ki, cfg.kd)))
        a = closed_loop_step_model(model, task, self.pid, P, positive_float("step", cfg.step))
        if not np.isfinite(a).all():
            raise ValueError("the PID closed-loop step test diverged; choose other PID gains (kp, ki, kd)")
        # the loop should settle to unit DC gain within the model horizon (reconstruction section 5)
        self.settling_error = float(np.abs(a[-1] - np.eye(task.ny)).max())
        self.core = FixedModelDMC(a, Horizons(cfg.horizon, cfg.control_horizon, cfg.lam, cfg.lam_rel),
                                  task.output_weights, cfg.use_preview)
        self.setpoint: np.ndarray | None = None
        self._no_limit = np.full(task.ny, np.inf)
        self.adaptive = bool(cfg.adaptive)
        self.model, self.h, self.step = model, self.core.h, float(cfg.step)
        self._w = np.tile(task.output_weights, cfg.horizon)
        self.y_pred: np.ndarray | None = None

    def _reset(self) -> None:
        self.core.reset()
        self.pid.reset()
        self.setpoint = self.y_pred = None

    def _fallback(self) -> None:
        self.core.reset()
        self.y_pred = None

    def _control(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        y_m = x[self.task.output_index]
        if self.setpoint is None:
            self.setpoint = y_m.copy()
        if self.adaptive:
            self.setpoint = self._adaptive_setpoint(x, y_m, R)
        else:
            dv = self.core.move(y_m, R, self.setpoint, self._no_limit)
            self.setpoint = self.setpoint + dv
            self.core.apply(dv)
        return self.pid(x, self.setpoint)

    def _adaptive_setpoint(self, x: np.ndarray, y_m: np.ndarray, R: np.ndarray) -> np.ndarray:
        """nMPC's adaptive move with the PID loop as the model and its setpoints as the inputs."""
        m, pid, h = self.model, self.pid, self.h
        V = self.setpoint[None, :] + np.vstack([np.zeros(self.task.ny), self.step * np.eye(self.task.ny)])
        Y = closed_loop_rollouts(m.kind, x, pid.integral, V, m.p_array, m.h, m.substeps, h.N, pid.out, pid.vel,
                                 pid.kp, pid.ki, pid.kd, pid.dt, pid.u_max)
        phi = y_m - self.y_pred if self.y_pred is not None else np.zeros_like(y_m)
        v, self.y_pred, status = adaptive_move(Y[0], fd_step_responses(Y, self.step),
                                               targets(R, h.N, self.core.use_preview),
                                               np.broadcast_to(phi, (h.N, phi.shape[0])), h.n_u, self._w,
                                               h.lam_abs, h.lam_rel, self.setpoint, self._no_limit)
        if status:
            raise NumericalTrouble(MOVE_TROUBLE[status])
        return v

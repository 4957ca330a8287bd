"""nMPC and SnMPC: DMC whose step responses and free response come from the nonlinear model.

Per sample (controllers-reconstruction.md sections 2.2 and 4), from the measured state x(t):

1. phi = y_m(t) - y_hat(t|t-1): the model correction of Eq. 5, added over the horizon.
2. Free response: simulate the model with u held at u(t-1) (+ the disturbance estimate) for N steps.
3. Step responses S_i: finite differences of rollouts with u(t-1) + delta e_k (one per input, all
   rollouts in one compiled batch call), or for SnMPC optionally the analytic 1/2 (i dt)^2 B(x).
4. The move from the DMC core; u(t) = sat(u(t-1) + du); store y_hat(t+1|t) for the next phi.

nMPC uses n_u moves with move suppression (Eq. 6); SnMPC is the single-move, unsuppressed special
case with per-step weights alpha (Eq. 7), whose closed form is the nu x nu solve of the core.

Offset-free tracking under parameter mismatch: because the free response is re-simulated from the
measured state, a wrong mass shows up as a predicted drift that a constant output bias phi cannot
cancel. ``disturbance_gain`` > 0 integrates the same one-step prediction error into an input-
disturbance estimate d (d += gain * pinv(Gamma) (x_m - x_hat), Gamma = d x(t+1) / d u), which the
model rollouts include; at steady state the prediction error, and with it the offset, vanishes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.base import AgentBase, NumericalTrouble, per_channel, positive_float, positive_int
from agents.dmc import MOVE_TROUBLE, Horizons, adaptive_move, fd_step_responses, targets
from nmpc_gym.dynamics import Model
from nmpc_gym.envs.base import TrackingTask

@njit(cache=True)
def _update_disturbance(d, B, ex, out, vel, dt, gain, d_max):
    """d + gain * pinv(Gamma) e, Gamma = [dt^2/2 B; dt B] = d[y; dy](t+1)/du, clipped to +-d_max.

    pinv(Gamma) e = B^-1 (c1 e_y + c2 e_dy) / (c1^2 + c2^2) since B is square and invertible.
    """
    c1, c2 = 0.5 * dt * dt, dt
    v = np.empty(out.shape[0])
    for i in range(out.shape[0]):
        v[i] = (c1 * ex[out[i]] + c2 * ex[vel[i]]) / (c1 * c1 + c2 * c2)
    d_new = d + gain * np.linalg.solve(B, v)
    return np.minimum(np.maximum(d_new, -d_max), d_max)


@dataclass(frozen=True)
class NMPCConfig:
    """Options of "nmpc" (adaptive nonlinear DMC). Defaults: reconstruction section 7.3.

    Attributes:
        horizon: prediction horizon N [samples].
        control_horizon: number of future moves n_u.
        lam: absolute move suppression; lam_rel: suppression relative to mean(diag(A'WA)).
        delta: finite-difference test step for the step responses (input units).
        use_preview: use the previewed reference trajectory (the tracking enhancement).
        disturbance_gain: integration gain of the input-disturbance estimate (0 disables it).
        phi_trend: ramp compensation of the model correction, phi_j = phi + j (phi - phi_prev) (the
            reconstruction's second reading of the "tracking enhancement"; off by default).
        substeps: RK4 sub-steps of the prediction model (None: the task's).
    """

    horizon: int = 20
    control_horizon: int = 2
    lam: float = 0.0
    lam_rel: float = 0.01
    delta: float = 1e-3
    use_preview: bool = True
    disturbance_gain: float = 0.5
    phi_trend: bool = False
    substeps: int | None = None


@dataclass(frozen=True)
class SnMPCConfig:
    """Options of "snmpc" (simplified nMPC: one move, no suppression, Eq. 7).

    Attributes:
        horizon: Nu, the number of future steps in the error optimisation.
        alpha: per-step weights alpha_i (a number or Nu numbers; the paper uses 1).
        sensitivity: "fd" (finite-difference simulation, default) or "analytic" (1/2 (i dt)^2 B(x)).
        delta, use_preview, disturbance_gain, phi_trend, substeps: as for nMPC.
    """

    horizon: int = 20
    alpha: float | tuple[float, ...] = 1.0
    sensitivity: str = "fd"
    delta: float = 1e-3
    use_preview: bool = True
    disturbance_gain: float = 0.5
    phi_trend: bool = False
    substeps: int | None = None


SENSITIVITIES = ("fd", "analytic")


class NonlinearDMC(AgentBase):
    """The adaptive nonlinear DMC law shared by nMPC and SnMPC (they differ only in configuration)."""

    def __init__(self, model: Model, task: TrackingTask, *, horizons: Horizons, alpha: np.ndarray,
                 sensitivity: str, delta: float, use_preview: bool, disturbance_gain: float, phi_trend: bool,
                 name: str) -> None:
        super().__init__(task)
        if sensitivity not in SENSITIVITIES:
            raise ValueError(f"sensitivity must be one of {list(SENSITIVITIES)}, got {sensitivity!r}")
        if not np.isfinite(disturbance_gain) or not 0 <= disturbance_gain <= 1:
            raise ValueError(f"disturbance_gain must be in [0, 1], got {disturbance_gain!r}")
        self.name = name
        self.model = model
        self.h = horizons
        self.sensitivity = sensitivity
        self.delta = positive_float("delta", delta)
        self.use_preview = bool(use_preview)
        self.disturbance_gain = float(disturbance_gain)
        self.phi_trend = bool(phi_trend)
        nu, N = task.nu, horizons.N
        self._j = np.arange(1, N + 1, dtype=np.float64)[:, None]
        # output weights over the horizon, alpha_i per step (SnMPC) times the task's output weights
        self.w = (alpha[:, None] * task.output_weights[None, :]).reshape(-1)
        # rollout inputs: row 0 the free response, row 1 + k the step on input k
        self._U = np.zeros((1 + nu, nu))
        self._steps = self.delta * np.eye(nu)
        self._i2 = 0.5 * (task.dt * np.arange(1, N + 1)) ** 2  # analytic sensitivity shape
        self._out = task.output_index
        self._vel = np.array(task.params.VELOCITY_INDEX)
        self._reset()

    def _reset(self) -> None:
        self.y_pred: np.ndarray | None = None  # y_hat(t|t-1) without the bias
        self.x_pred: np.ndarray | None = None  # x_hat(t|t-1) for the disturbance estimate
        self.phi_prev: np.ndarray | None = None
        self.d = np.zeros(self.task.nu)

    def _fallback(self) -> None:
        self.y_pred = self.x_pred = self.phi_prev = None

    def _control(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        h, model = self.h, self.model
        y_m = x[self._out]
        if self.disturbance_gain > 0 and self.x_pred is not None:
            # one-step prediction error of the full state -> input disturbance (least squares)
            self.d = _update_disturbance(self.d, model.input_gain(x), x - self.x_pred, self._out, self._vel,
                                         model.dt, self.disturbance_gain, self.u_max)
        phi = y_m - self.y_pred if self.y_pred is not None else np.zeros_like(y_m)
        if self.phi_trend and self.phi_prev is not None:  # ramp compensation: phi_j = phi + j (phi - phi_prev)
            phi_h = phi + self._j * (phi - self.phi_prev)
        else:
            phi_h = np.broadcast_to(phi, (h.N, phi.shape[0]))
        self.phi_prev = phi
        self._U[:] = self.u_prev + self.d
        if self.sensitivity == "fd":
            self._U[1:] += self._steps
            Y = model.rollout_outputs(x, self._U, h.N)
            S = fd_step_responses(Y, self.delta)
        else:
            Y = model.rollout_outputs(x, self._U[:1], h.N)
            S = np.ascontiguousarray(self._i2[:, None, None] * model.input_gain(x)[None])
        u, self.y_pred, status = adaptive_move(Y[0], S, targets(R, h.N, self.use_preview), phi_h, h.n_u, self.w,
                                               h.lam_abs, h.lam_rel, self.u_prev, self.u_max)
        if status:
            raise NumericalTrouble(MOVE_TROUBLE[status])
        if self.disturbance_gain > 0:
            self.x_pred = model.step(x, u + self.d)
        return u


def make_nmpc(model: Model, task: TrackingTask, cfg: NMPCConfig) -> NonlinearDMC:
    N = positive_int("horizon", cfg.horizon)
    return NonlinearDMC(model, task, horizons=Horizons(N, cfg.control_horizon, cfg.lam, cfg.lam_rel),
                        alpha=np.ones(N), sensitivity="fd", delta=cfg.delta, use_preview=cfg.use_preview,
                        disturbance_gain=cfg.disturbance_gain, phi_trend=cfg.phi_trend, name="nmpc")


def make_snmpc(model: Model, task: TrackingTask, cfg: SnMPCConfig) -> NonlinearDMC:
    N = positive_int("horizon", cfg.horizon)
    alpha = per_channel("alpha", cfg.alpha, N)
    if not alpha.any():
        raise ValueError("alpha must not be all zero")
    return NonlinearDMC(model, task, horizons=Horizons(N, 1, 0.0, 0.0), alpha=alpha,
                        sensitivity=cfg.sensitivity, delta=cfg.delta, use_preview=cfg.use_preview,
                        disturbance_gain=cfg.disturbance_gain, phi_trend=cfg.phi_trend, name="snmpc")

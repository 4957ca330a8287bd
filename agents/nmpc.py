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

from agents.base import AgentBase, NumericalTrouble
from agents.dmc import MOVE_TROUBLE, OK, DMCTuning, adaptive_move, fd_step_responses, targets
from nmpc_gym import validation
from nmpc_gym.dynamics import Model
from nmpc_gym.envs.base import TrackingTask

SENSITIVITIES = ("fd", "analytic")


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
class PredictionTuning:
    """How nMPC and SnMPC use their nonlinear model (composed into their configs).

    Attributes:
        delta: finite-difference test step for the step responses (input units).
        disturbance_gain: integration gain of the input-disturbance estimate in [0, 1] (0 disables it).
        phi_trend: ramp compensation of the model correction, phi_j = phi + j (phi - phi_prev) (the
            reconstruction's second reading of the "tracking enhancement"; off by default).
        substeps: RK4 sub-steps of the prediction model (None: the task's).
    """

    delta: float = 1e-3
    disturbance_gain: float = 0.5
    phi_trend: bool = False
    substeps: int | None = None

    def __post_init__(self) -> None:
        validation.real("delta", self.delta, positive=True)
        gain = validation.real("disturbance_gain", self.disturbance_gain, nonneg=True)
        if gain > 1:
            raise ValueError(f"disturbance_gain must be in [0, 1], got {self.disturbance_gain!r}")
        validation.boolean("phi_trend", self.phi_trend)
        if self.substeps is not None:
            validation.integer("substeps", self.substeps, minimum=1)


@dataclass(frozen=True)
class NMPCConfig:
    """Options of "nmpc" (adaptive nonlinear DMC). Defaults: reconstruction section 7.3.

    Attributes:
        dmc: horizon N, control_horizon n_u, lam, lam_rel, use_preview (``DMCTuning``).
        prediction: delta, disturbance_gain, phi_trend, substeps (``PredictionTuning``).
    """

    dmc: DMCTuning = DMCTuning()
    prediction: PredictionTuning = PredictionTuning()


@dataclass(frozen=True)
class SnMPCConfig:
    """Options of "snmpc" (simplified nMPC: one move, no suppression, Eq. 7).

    Attributes:
        horizon: Nu, the number of future steps in the error optimisation.
        alpha: per-step weights alpha_i (a number or Nu numbers, not all zero; the paper uses 1).
        sensitivity: "fd" (finite-difference simulation, default) or "analytic" (1/2 (i dt)^2 B(x)).
        use_preview: as for nMPC.
        prediction: delta, disturbance_gain, phi_trend, substeps (``PredictionTuning``).
    """

    horizon: int = 20
    alpha: float | tuple[float, ...] = 1.0
    sensitivity: str = "fd"
    use_preview: bool = True
    prediction: PredictionTuning = PredictionTuning()

    def __post_init__(self) -> None:
        validation.integer("horizon", self.horizon, minimum=1)
        alpha = validation.vector("alpha", self.alpha, self.horizon, nonneg=True)
        if not alpha.any():
            raise ValueError("alpha must not be all zero")
        validation.choice("sensitivity", self.sensitivity, SENSITIVITIES)
        validation.boolean("use_preview", self.use_preview)

    @property
    def dmc(self) -> DMCTuning:
        """SnMPC as the DMC core sees it: one move, no suppression."""
        return DMCTuning(horizon=self.horizon, control_horizon=1, lam=0.0, lam_rel=0.0, use_preview=self.use_preview)


class NonlinearDMC(AgentBase):
    """The adaptive nonlinear DMC law shared by nMPC and SnMPC (they differ only in configuration)."""

    def __init__(self, model: Model, task: TrackingTask, *, tuning: DMCTuning, alpha: np.ndarray, sensitivity: str,
                 prediction: PredictionTuning, name: str) -> None:
        super().__init__(task)
        self.name = name
        self.model = model
        self.tuning = tuning
        self.sensitivity = sensitivity
        self.prediction = prediction
        nu, N = task.nu, tuning.horizon
        self._j = np.arange(1, N + 1, dtype=np.float64)[:, None]
        # output weights over the horizon, alpha_i per step (SnMPC) times the task's output weights
        self.w = (alpha[:, None] * task.output_weights[None, :]).reshape(-1)
        # rollout inputs: row 0 the free response, row 1 + k the step on input k
        self._U = np.zeros((1 + nu, nu))
        self._steps = prediction.delta * np.eye(nu)
        self._i2 = 0.5 * (task.dt * np.arange(1, N + 1)) ** 2  # analytic sensitivity shape
        self._out = task.output_index
        self._vel = np.array(task.plant.velocity_index, dtype=np.int64)
        self._reset()

    def _reset(self) -> None:
        self.y_pred: np.ndarray | None = None  # y_hat(t|t-1) without the bias
        self.x_pred: np.ndarray | None = None  # x_hat(t|t-1) for the disturbance estimate
        self.phi_prev: np.ndarray | None = None
        self.d = np.zeros(self.task.nu)

    def _fallback(self) -> None:
        self.y_pred = self.x_pred = self.phi_prev = None

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        t, model, pr = self.tuning, self.model, self.prediction
        N = t.horizon
        y_m = x[self._out]
        if pr.disturbance_gain > 0 and self.x_pred is not None:
            # one-step prediction error of the full state -> input disturbance (least squares)
            self.d = _update_disturbance(self.d, model.input_gain(x), x - self.x_pred, self._out, self._vel,
                                         model.dt, pr.disturbance_gain, self.u_max)
        phi = y_m - self.y_pred if self.y_pred is not None else np.zeros_like(y_m)
        if pr.phi_trend and self.phi_prev is not None:  # ramp compensation: phi_j = phi + j (phi - phi_prev)
            phi_h = phi + self._j * (phi - self.phi_prev)
        else:
            phi_h = np.broadcast_to(phi, (N, phi.shape[0]))
        self.phi_prev = phi
        self._U[:] = self.u_prev + self.d
        if self.sensitivity == "fd":
            self._U[1:] += self._steps
            Y = model.rollout_outputs(x, self._U, N)
            S = fd_step_responses(Y, pr.delta)
        else:
            Y = model.rollout_outputs(x, self._U[:1], N)
            S = np.ascontiguousarray(self._i2[:, None, None] * model.input_gain(x)[None])
        u, self.y_pred, status = adaptive_move(Y[0], S, targets(r_preview, N, t.use_preview), phi_h,
                                               t.control_horizon, self.w, t.lam, t.lam_rel, self.u_prev, self.u_max)
        if status != OK:
            raise NumericalTrouble(MOVE_TROUBLE[status])
        if pr.disturbance_gain > 0:
            self.x_pred = model.step(x, u + self.d)
        return u


def make_nmpc(model: Model, task: TrackingTask, cfg: NMPCConfig) -> NonlinearDMC:
    return NonlinearDMC(model, task, tuning=cfg.dmc, alpha=np.ones(cfg.dmc.horizon), sensitivity="fd",
                        prediction=cfg.prediction, name="nmpc")


def make_snmpc(model: Model, task: TrackingTask, cfg: SnMPCConfig) -> NonlinearDMC:
    return NonlinearDMC(model, task, tuning=cfg.dmc, alpha=validation.vector("alpha", cfg.alpha, cfg.horizon),
                        sensitivity=cfg.sensitivity, prediction=cfg.prediction, name="snmpc")

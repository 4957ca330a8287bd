"""nMPC and SnMPC: DMC whose step responses and free response come from the nonlinear model.

Per sample (controllers-reconstruction.md sections 2.2 and 4), from the measured state x(t):

1. phi = y_m(t) - y_hat(t|t-1): the model correction of Eq. 5, added over the horizon.
2. Free response: simulate the model with u held at u(t-1) (+ the disturbance estimate) for N steps.
3. Step responses S_i: finite differences of rollouts with u(t-1) + delta e_k (one per input, all
   rollouts in one compiled batch call), or for SnMPC optionally the analytic 1/2 (i dt)^2 B(x).
4. The move from the DMC core; u(t) = sat(u(t-1) + du); store y_hat(t+1|t) for the next phi.

nMPC plans n_moves (control_horizon) moves with move suppression (Eq. 6); SnMPC is the single-move, unsuppressed special
case with per-step weights alpha (Eq. 7), whose closed form is the nu x nu solve of the core.

Offset-free tracking under parameter mismatch: because the free response is re-simulated from the
measured state, a wrong mass shows up as a predicted drift that a constant output bias phi cannot
cancel. ``disturbance_gain`` > 0 integrates the same one-step prediction error into an input-
disturbance estimate d (d += gain * pinv(Gamma) (x_m - x_hat), Gamma = d x(t+1) / d u), which the
model rollouts include; at steady state the prediction error, and with it the offset, vanishes.

The check of the previewed reference against the input limits is this module's compiled kernel
(``reference_input_excess``, a template compiled per plant by ``nmpc_gym.dynamics.integrators.specialise``).
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import numpy as np

from agents.base import AgentBase, NumericalTrouble
from agents.dmc_core import DMCTuning, adaptive_move, fd_step_responses, targets
from agents.correction import ModelCorrection
from agents.disturbance import disturbance_gain
from agents.qp import MOVE_TROUBLE, OK
from agents.observer import EstimatorTuning
from nmpc_gym import validation
from nmpc_gym.dynamics import Model, PlantDefinition
from nmpc_gym.dynamics.integrators import deriv, specialise
from nmpc_gym.task import TrackingTask

SENSITIVITIES = ("fd", "analytic")
KERNELS = ("reference_input_excess",)  # templates compiled per plant (``kernels_for``)


def reference_input_excess(r_preview, dt, p, out, vel, nx, nu, u_max, n):
    """Share of the previewed samples k = 1..n whose feed-forward input exceeds the limits.

    The feed-forward input is the one that makes the output follow r exactly at sample k: from the state
    with outputs r_k, velocities r'_k and any other state 0, u = B^-1 (r''_k - a) with a the output
    acceleration at u = 0 and B = d(output acceleration)/du (central differences, as the dynamics'
    ``input_gain``); r' and r'' by central differences of the preview r_preview, which needs n + 2 rows.
    Allocation-free per sample and with a closed-form solve for one or two inputs (this runs every act of
    nMPC and SnMPC).
    """
    ny = out.shape[0]
    x = np.zeros(nx)
    f0 = np.empty(nx)
    fp = np.empty(nx)
    fm = np.empty(nx)
    u = np.zeros(nu)
    acc = np.empty(ny)
    B = np.empty((ny, nu))
    bad = 0
    for k in range(1, n + 1):
        for j in range(ny):
            x[out[j]] = r_preview[k, j]
            x[vel[j]] = (r_preview[k + 1, j] - r_preview[k - 1, j]) / (2.0 * dt)
        deriv(x, u, p, f0)
        for i in range(nu):  # input_gain's central differences, inlined: calling it costs 3 us per act (measured)
            u[i] = 1.0
            deriv(x, u, p, fp)
            u[i] = -1.0
            deriv(x, u, p, fm)
            u[i] = 0.0
            for j in range(ny):
                B[j, i] = 0.5 * (fp[vel[j]] - fm[vel[j]])
        for j in range(ny):
            acc[j] = (r_preview[k + 1, j] - 2.0 * r_preview[k, j] + r_preview[k - 1, j]) / (dt * dt) - f0[vel[j]]
        if nu == 1:
            v0 = acc[0] / B[0, 0]
            exceeded = not abs(v0) <= u_max[0]  # also for non-finite values
        elif nu == 2:
            det = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
            v0 = (B[1, 1] * acc[0] - B[0, 1] * acc[1]) / det
            v1 = (B[0, 0] * acc[1] - B[1, 0] * acc[0]) / det
            exceeded = not (abs(v0) <= u_max[0] and abs(v1) <= u_max[1])
        else:
            v = np.linalg.solve(B, acc)
            exceeded = False
            for i in range(nu):
                if not abs(v[i]) <= u_max[i]:
                    exceeded = True
        if exceeded:
            bad += 1
    return bad / n


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


def feed_forward_excess(model: Model, r_preview: np.ndarray, n: int, u_max: np.ndarray) -> float:
    """Share of the next n previewed samples that the limits cannot follow: their feed-forward input
    (the one that keeps the model's output exactly on r, from the state (r, r')) exceeds ``u_max``.

    ``r_preview`` is (>= n + 2, ny), row 0 the current time (``reference_input_excess`` compiled for the
    model's plant). Meaningful for plants whose state is (outputs, their velocities), as all shipped plants.
    """
    return kernels_for(model.plant).reference_input_excess(
        r_preview, model.dt, model.p_array, model.output_index, model.velocity_index, model.nx, model.nu, u_max, n
    )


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
        disturbance_gain(self.disturbance_gain)
        validation.boolean("phi_trend", self.phi_trend)
        if self.substeps is not None:
            validation.integer("substeps", self.substeps, minimum=1)


@dataclass(frozen=True)
class LimitTuning:
    """What nMPC and SnMPC do when the reference asks for more than the actuators give.

    Every sample the previewed reference is checked against the input limits: the feed-forward input
    that would keep the model's output exactly on r (``feed_forward_excess``) is computed over
    the next ``limit_horizon`` samples. When more than ``limit_share`` of them exceed the limits, the
    move is planned over that longer horizon with moves at the samples ``limit_moves`` (input blocking:
    room to plan the braking, which the default 0.2 s horizon with 2 consecutive moves cannot see) and
    suppression ``limit_lam_rel``; otherwise the agent's own configuration is used unchanged.

    Attributes:
        limit_mode: enable the check (False: the agent's configuration always, the paper's behaviour).
        limit_horizon: horizon of the check and of the limits plan [samples].
        limit_moves: samples of the limits plan's moves (strictly increasing, from 0, < limit_horizon).
        limit_lam_rel: relative move suppression of the limits plan.
        limit_share: share of the checked samples whose feed-forward input exceeds the limits that
            switches to the limits plan, in (0, 1].
    """

    limit_mode: bool = True
    limit_horizon: int = 40
    limit_moves: tuple[int, ...] = (0, 2, 6, 12, 20, 30)
    limit_lam_rel: float = 0.01
    limit_share: float = 0.25

    def __post_init__(self) -> None:
        validation.boolean("limit_mode", self.limit_mode)
        N = validation.integer("limit_horizon", self.limit_horizon, minimum=2)
        if not isinstance(self.limit_moves, (tuple, list, np.ndarray)):
            raise ValueError(f"limit_moves must be a sequence of samples, e.g. (0, 2, 6), got {self.limit_moves!r}")
        moves = tuple(validation.integer("limit_moves", m, minimum=0) for m in self.limit_moves)
        if not moves or moves[0] != 0 or any(b <= a for a, b in zip(moves, moves[1:], strict=False)) or moves[-1] >= N:
            raise ValueError(
                f"limit_moves must be strictly increasing samples starting at 0 and below "
                f"limit_horizon = {N}, got {self.limit_moves!r}"
            )
        object.__setattr__(self, "limit_moves", moves)
        validation.real("limit_lam_rel", self.limit_lam_rel, nonneg=True)
        share = validation.real("limit_share", self.limit_share, positive=True)
        if share > 1:
            raise ValueError(f"limit_share must be in (0, 1], got {self.limit_share!r}")


@dataclass(frozen=True)
class NMPCConfig:
    """Options of "nmpc" (adaptive nonlinear DMC). Defaults: reconstruction section 7.3.

    Attributes:
        tuning: horizon N, control_horizon n_moves, lam, lam_rel, use_preview (``DMCTuning``).
        prediction: delta, disturbance_gain, phi_trend, substeps (``PredictionTuning``).
        limits: limit_mode, limit_horizon, limit_moves, limit_lam_rel, limit_share (``LimitTuning``).
        observer: estimator, delay_compensation, position_noise, process_noise (``EstimatorTuning``).
    """

    tuning: DMCTuning = DMCTuning()
    prediction: PredictionTuning = PredictionTuning()
    limits: LimitTuning = LimitTuning()
    observer: EstimatorTuning = EstimatorTuning()

    def __post_init__(self) -> None:
        validation.parts(self)

    @property
    def substeps(self) -> int | None:
        return self.prediction.substeps


@dataclass(frozen=True)
class SnMPCConfig:
    """Options of "snmpc" (simplified nMPC: one move, no suppression, Eq. 7).

    Attributes:
        horizon: N (the paper's Nu), the number of future steps in the error optimisation.
        alpha: per-step weights alpha_i (a number or N numbers, not all zero; the paper uses 1).
        sensitivity: "fd" (finite-difference simulation, default) or "analytic" (1/2 (i dt)^2 B(x)).
        use_preview: as for nMPC.
        prediction: delta, disturbance_gain, phi_trend, substeps (``PredictionTuning``).
        limits: as for nMPC (``LimitTuning``); the limits plan is the same for both agents (uniform
            weights instead of alpha, its own suppression), so SnMPC's simplification applies while the
            reference is within reach.
        observer: as for nMPC (``EstimatorTuning``).
    """

    horizon: int = 20
    alpha: float | tuple[float, ...] = 1.0
    sensitivity: str = "fd"
    use_preview: bool = True
    prediction: PredictionTuning = PredictionTuning()
    limits: LimitTuning = LimitTuning()
    observer: EstimatorTuning = EstimatorTuning()

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.integer("horizon", self.horizon, minimum=1)
        alpha = validation.vector("alpha", self.alpha, self.horizon, nonneg=True)
        if not alpha.any():
            raise ValueError("alpha must not be all zero")
        validation.choice("sensitivity", self.sensitivity, SENSITIVITIES)
        validation.boolean("use_preview", self.use_preview)

    @property
    def substeps(self) -> int | None:
        return self.prediction.substeps

    @property
    def tuning(self) -> DMCTuning:
        """SnMPC as the DMC core sees it: one move, no suppression."""
        return DMCTuning(horizon=self.horizon, control_horizon=1, lam=0.0, lam_rel=0.0, use_preview=self.use_preview)


@dataclass(frozen=True)
class _Plan:
    """One move parametrisation of the nonlinear DMC law: horizon, move samples, weights, suppression."""

    N: int
    move_times: np.ndarray
    w: np.ndarray  # output weights over the horizon, flattened (N ny,)
    lam: float
    lam_rel: float
    use_preview: bool
    j: np.ndarray  # 1..N as a column (phi_trend)
    i2: np.ndarray  # 1/2 (i dt)^2, i = 1..N (analytic sensitivities)

    @classmethod
    def make(
        cls, N: int, move_times: np.ndarray, w: np.ndarray, lam: float, lam_rel: float, use_preview: bool, dt: float
    ) -> _Plan:
        return cls(
            N,
            np.asarray(move_times, dtype=np.int64),
            w,
            lam,
            lam_rel,
            use_preview,
            np.arange(1, N + 1, dtype=np.float64)[:, None],
            0.5 * (dt * np.arange(1, N + 1)) ** 2,
        )


class NonlinearDMC(AgentBase):
    """The adaptive nonlinear DMC law shared by nMPC and SnMPC (they differ only in configuration)."""

    def __init__(
        self,
        model: Model,
        task: TrackingTask,
        *,
        tuning: DMCTuning,
        alpha: np.ndarray,
        sensitivity: str,
        prediction: PredictionTuning,
        limits: LimitTuning,
        name: str,
    ) -> None:
        super().__init__(task)
        self.name = name
        self.model = model
        self.tuning = tuning
        self.sensitivity = sensitivity
        self.prediction = prediction
        self.limits = limits
        nu, q = task.nu, task.output_weights
        # the agent's own plan: alpha_i per step (SnMPC) times the task's output weights
        self.plan = _Plan.make(
            tuning.horizon,
            tuning.move_times,
            (alpha[:, None] * q[None, :]).reshape(-1),
            tuning.lam,
            tuning.lam_rel,
            tuning.use_preview,
            task.dt,
        )
        self.limits_plan = _Plan.make(
            limits.limit_horizon,
            np.array(limits.limit_moves),
            np.tile(q, limits.limit_horizon),
            0.0,
            limits.limit_lam_rel,
            True,
            task.dt,
        )
        # the check needs the state to be (outputs, velocities) and a preview beyond the current sample
        self._check_limits = limits.limit_mode and task.nx == 2 * task.ny and task.preview >= 3
        self._n_check = min(limits.limit_horizon, task.preview - 1)
        # rollout inputs: row 0 the free response, row 1 + k the step on input k
        self._U = np.zeros((1 + nu, nu))
        self._steps = prediction.delta * np.eye(nu)
        self.correction = ModelCorrection(model, task, prediction.disturbance_gain)
        self._reset()

    def _reset(self) -> None:
        self.phi_prev: np.ndarray | None = None
        self.correction.reset()

    def _fallback(self) -> None:
        self.phi_prev = None
        self.correction.forget()

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        model, pr = self.model, self.prediction
        beyond = (
            self._check_limits
            and feed_forward_excess(model, r_preview, self._n_check, self.u_max) > self.limits.limit_share
        )
        plan = self.limits_plan if beyond else self.plan
        self.last_info["limits_plan"] = beyond
        N = plan.N
        d, phi = self.correction.update(x)
        if pr.phi_trend and self.phi_prev is not None:  # ramp compensation: phi_j = phi + j (phi - phi_prev)
            phi_h = phi + plan.j * (phi - self.phi_prev)
        else:
            phi_h = np.broadcast_to(phi, (N, phi.shape[0]))
        self.phi_prev = phi
        self._U[:] = self.u_prev + d
        if self.sensitivity == "fd":
            self._U[1:] += self._steps
            Y = model.rollout_outputs(x, self._U, N)
            S = fd_step_responses(Y, pr.delta)
        else:
            Y = model.rollout_outputs(x, self._U[:1], N)
            S = np.ascontiguousarray(plan.i2[:, None, None] * model.input_gain(x)[None])
        u, y_next, status = adaptive_move(
            Y[0],
            S,
            targets(r_preview, N, plan.use_preview),
            phi_h,
            plan.move_times,
            plan.w,
            plan.lam,
            plan.lam_rel,
            self.u_prev,
            self.u_max,
        )
        if status != OK:
            raise NumericalTrouble(MOVE_TROUBLE[status])
        self.correction.predict(x, u, y_next)
        return u


def make_nmpc(model: Model, task: TrackingTask, cfg: NMPCConfig) -> NonlinearDMC:
    return NonlinearDMC(
        model,
        task,
        tuning=cfg.tuning,
        alpha=np.ones(cfg.tuning.horizon),
        sensitivity="fd",
        prediction=cfg.prediction,
        limits=cfg.limits,
        name="nmpc",
    )


def make_snmpc(model: Model, task: TrackingTask, cfg: SnMPCConfig) -> NonlinearDMC:
    return NonlinearDMC(
        model,
        task,
        tuning=cfg.tuning,
        alpha=validation.vector("alpha", cfg.alpha, cfg.horizon),
        sensitivity=cfg.sensitivity,
        prediction=cfg.prediction,
        limits=cfg.limits,
        name="snmpc",
    )

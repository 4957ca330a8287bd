"""gnmpc: real-time Gauss-Newton single-shooting NMPC grown from the DMC core.

nMPC linearises around a constant held input and plans two suppressed moves. gnmpc keeps the DMC
machinery (compiled rollouts of the plant's kernel, the model correction phi, nMPC's input-disturbance
estimate, the box QP) and removes those approximations:

* the sensitivity (dynamic) matrix G = dY/dU is taken along the previous optimal input trajectory,
  shifted by one sample, by forward sensitivities of the compiled RK4 step
  (``Model.shooting_sensitivities``), not from step responses around a held input;
* every sample of the horizon is a free move (control horizon = N, no blocking);
* the cost is the full NMPC's (``agents.costs``): "tracking", the task's output weights and a move-rate
  weight, or "task", exactly the env's stage cost; no heuristic move suppression;
* one Gauss-Newton iteration per sample by default (a real-time iteration; ``iterations`` for more),
  each the box-constrained QP in the N nu inputs: min 1/2 U'HU - g'U, |U| <= u_max.

With the linearisation point U0, prediction Y(U) ~ Y0 + phi + G (U - U0) and the QP is
H = G'QG + D'W D (+ diag(w_u) for "task"), g = G'Q (r - Y0 - phi + G U0) + D'W c, D the differencing
matrix with the last applied input in c, r the previewed reference over the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.base import AgentBase, NumericalTrouble
from agents.costs import COSTS, DU_WEIGHT_FACTOR, check_du_weight, require_preview
from agents.correction import ModelCorrection
from agents.estimation import disturbance_gain
from agents.qp import DIVERGENCE_LIMIT, DIVERGING, MOVE_TROUBLE, OK, QP_FAILED, box_qp
from nmpc_gym import validation
from nmpc_gym.dynamics import Model
from nmpc_gym.task import TrackingTask


@dataclass(frozen=True)
class GNMPCConfig:
    """Options of "gnmpc".

    Attributes:
        horizon: prediction and control horizon N [samples]; the env's preview must cover it.
        cost: "tracking" (output error and move rate, as nlmpc's default) or "task" (the env's stage cost).
        du_weight: move-rate weight per input of the tracking cost (None: 0.01 x the task's input weights,
            as nlmpc).
        iterations: Gauss-Newton iterations per sample (1: the real-time iteration).
        disturbance_gain: nMPC's input-disturbance estimate gain in [0, 1] (0: off).
        substeps: RK4 sub-steps of the prediction model (None: the task's).
    """

    horizon: int = 30
    cost: str = "tracking"
    du_weight: float | tuple[float, ...] | None = None
    iterations: int = 1
    disturbance_gain: float = 0.5
    substeps: int | None = None

    def __post_init__(self) -> None:
        validation.integer("horizon", self.horizon, minimum=1)
        validation.choice("cost", self.cost, COSTS)
        validation.integer("iterations", self.iterations, minimum=1)
        check_du_weight(self.du_weight, self.cost)
        disturbance_gain(self.disturbance_gain)
        if self.substeps is not None:
            validation.integer("substeps", self.substeps, minimum=1)


@njit(cache=True, nogil=True)
def gauss_newton_qp(G, Y0, phi, r_ahead, U0, q, w_du, w_u, u_prev):
    """(H, g) of the Gauss-Newton QP in the stacked inputs U (N nu,) (see the module docstring).

    q (ny,) output weights, w_du (nu,) move-rate weights, w_u (nu,) input weights (zeros for "tracking").
    """
    Nny, Nnu = G.shape
    ny, nu = q.shape[0], u_prev.shape[0]
    N = Nnu // nu
    b = np.empty(Nny)  # the target of G U: r - Y0 - phi + G U0
    GU0 = G @ U0
    for i in range(N):
        for a in range(ny):
            b[i * ny + a] = r_ahead[i, a] - Y0[i, a] - phi[a] + GU0[i * ny + a]
    Gq = G.copy()
    for r in range(Nny):
        for c in range(Nnu):
            Gq[r, c] *= q[r % ny]
    H = G.T @ Gq
    g = Gq.T @ b
    for j in range(N):  # move rate: (u_j - u_{j-1})^2 w_du, u_{-1} = u_prev; input: u_j^2 w_u
        for k in range(nu):
            i = j * nu + k
            H[i, i] += w_du[k] + w_u[k]
            if j + 1 < N:
                H[i, i] += w_du[k]
                H[i, i + nu] -= w_du[k]
                H[i + nu, i] -= w_du[k]
            if j == 0:
                g[i] += w_du[k] * u_prev[k]
    return H, g


@njit(cache=True, nogil=True)
def gauss_newton_step(G, Y0, phi, r_ahead, U_lin, q, w_du, w_u, u_prev, lo, hi, cold):
    """One Gauss-Newton iteration: the QP data and its box-constrained solution, (inputs, status).

    status: OK, DIVERGING (a non-finite or diverging prediction) or QP_FAILED. Warm (the linearisation
    point is the shifted previous solution) the active-set methods start there; cold (first sample) at
    the clipped unconstrained optimum, whose active set is close to the final one.
    """
    if not (np.all(np.isfinite(Y0)) and np.all(np.isfinite(G))) or np.abs(Y0).max() > DIVERGENCE_LIMIT:
        return U_lin.copy(), DIVERGING
    H, g = gauss_newton_qp(G, Y0, phi, r_ahead, U_lin, q, w_du, w_u, u_prev)
    start = np.minimum(np.maximum(np.linalg.solve(H, g), lo), hi) if cold else U_lin
    v, ok = box_qp(H, g, lo, hi, start)
    if not ok or not np.all(np.isfinite(v)):
        return v, QP_FAILED
    return v, OK


class GNMPC(AgentBase):
    """Real-time Gauss-Newton single-shooting NMPC on the compiled model (see the module docstring)."""

    name = "gnmpc"

    def __init__(self, model: Model, task: TrackingTask, cfg: GNMPCConfig) -> None:
        super().__init__(task)
        N = cfg.horizon
        require_preview(task, N, "gnmpc")
        self.model, self.cfg = model, cfg
        nu = task.nu
        du = DU_WEIGHT_FACTOR * task.input_weights if cfg.du_weight is None else cfg.du_weight
        self.w_du = validation.vector("du_weight", du, nu, nonneg=True) if cfg.cost == "tracking" else np.zeros(nu)
        self.w_u = task.input_weights.copy() if cfg.cost == "task" else np.zeros(nu)
        self._lo = -np.tile(task.u_max, N)
        self._hi = np.tile(task.u_max, N)
        self.correction = ModelCorrection(model, task, cfg.disturbance_gain)
        self._reset()

    def _reset(self) -> None:
        self.U: np.ndarray | None = None  # the last optimal input trajectory (N, nu)
        self.correction.reset()

    def _fallback(self) -> None:
        self.U = None
        self.correction.forget()

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        model, cfg, N, nu = self.model, self.cfg, self.cfg.horizon, self.task.nu
        d, phi = self.correction.update(x)
        cold = self.U is None
        if cold:  # first sample: linearise along the last input held
            U = np.tile(self.u_prev, (N, 1))
        else:  # shift by one sample, the last input repeated
            U = self.U
            U[:-1] = U[1:]
        r_ahead = r_preview[1 : N + 1]  # r(t+1..t+N)
        for _ in range(cfg.iterations):
            Y0, G = model.shooting_sensitivities(x, U, d)
            v, status = gauss_newton_step(
                G,
                Y0,
                phi,
                r_ahead,
                U.reshape(-1),
                self.task.output_weights,
                self.w_du,
                self.w_u,
                self.u_prev,
                self._lo,
                self._hi,
                cold,
            )
            if status != OK:
                raise NumericalTrouble(MOVE_TROUBLE[status])
            U, cold = v.reshape(N, nu), False
        self.U = U
        u = np.minimum(np.maximum(U[0], -self.u_max), self.u_max)  # within the QP's bounds already, up to rounding
        self.correction.predict(x, u)  # phi from the model's next output F(x, u + d)
        self.last_info["iterations"] = cfg.iterations
        return u


def make_gnmpc(model: Model, task: TrackingTask, cfg: GNMPCConfig) -> GNMPC:
    return GNMPC(model, task, cfg)

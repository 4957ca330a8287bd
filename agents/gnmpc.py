"""gnmpc: real-time Gauss-Newton single-shooting NMPC grown from the DMC core.

nMPC linearises around a constant held input and plans two suppressed moves. gnmpc keeps the DMC
machinery (compiled rollouts of the plant's kernel, the model correction phi, nMPC's input-disturbance
estimate, the box QP) and removes those approximations:

* the sensitivity (dynamic) matrix G = dY/dU is taken along the previous optimal input trajectory,
  shifted by one sample, by forward sensitivities of the compiled RK4 step
  (``shooting_sensitivities``), not from step responses around a held input;
* every sample of the horizon is a free move (control horizon = N, no blocking);
* the cost is the full NMPC's (``agents.costs``): "tracking", the task's output weights and a move-rate
  weight, or "task", exactly the env's stage cost; no heuristic move suppression;
* one Gauss-Newton iteration per sample by default (a real-time iteration; ``iterations`` for more),
  each the box-constrained QP in the N nu inputs: min 1/2 U'HU - g'U, |U| <= u_max.

With the linearisation point U0, prediction Y(U) ~ Y0 + phi + G (U - U0) and the QP is
H = G'QG + D'W D (+ diag(w_u) for "task"), g = G'Q (r - Y0 - phi + G U0) + D'W c, D the differencing
matrix with the last applied input in c, r the previewed reference over the horizon.

The sensitivities are this module's compiled kernel (``shooting_sensitivities``, a template compiled per plant
by ``nmpc_gym.dynamics.integrators.specialise``, stepping the plant with the dynamics' RK4).
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.base import AgentBase, NumericalTrouble
from agents.costs import COSTS, DU_WEIGHT_FACTOR, check_du_weight, require_preview
from agents.correction import ModelCorrection
from agents.disturbance import disturbance_gain
from agents.qp import DIVERGENCE_LIMIT, DIVERGING, MOVE_TROUBLE, OK, QP_FAILED, box_qp
from agents.observer import EstimatorTuning
from nmpc_gym import validation
from nmpc_gym.dynamics import Model, PlantDefinition
from nmpc_gym.dynamics.integrators import deriv, rk4_advance, rk4_inplace, specialise
from nmpc_gym.task import TrackingTask

KERNELS = ("input_sensitivities", "shooting_sensitivities")  # templates compiled per plant (``kernels_for``)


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
        observer: estimator, delay_compensation, position_noise, process_noise (``EstimatorTuning``).
    """

    horizon: int = 30
    cost: str = "tracking"
    du_weight: float | tuple[float, ...] | None = None
    iterations: int = 1
    disturbance_gain: float = 0.5
    substeps: int | None = None
    observer: EstimatorTuning = EstimatorTuning()

    def __post_init__(self) -> None:
        validation.parts(self)
        validation.integer("horizon", self.horizon, minimum=1)
        validation.choice("cost", self.cost, COSTS)
        validation.integer("iterations", self.iterations, minimum=1)
        check_du_weight(self.du_weight, self.cost)
        disturbance_gain(self.disturbance_gain)
        if self.substeps is not None:
            validation.integer("substeps", self.substeps, minimum=1)


def input_sensitivities(Phi, Gam, out):
    """G (N ny, N nu) with G[i ny + a, j nu + b] = d y_{i+1, a} / d u_{j, b}, from the periods' transitions Phi
    (N, nx, nx) and input matrices Gam (N, nx, nu): the forward sensitivity recursion."""
    N, nx, nu = Gam.shape
    ny = out.shape[0]
    G = np.zeros((N * ny, N * nu))
    M = np.empty((nx, nu))
    Mn = np.empty((nx, nu))
    for j in range(N):  # input u_j: x_{j+1} sensitivity Gamma_j, then propagated by Phi_{j+1}, Phi_{j+2}, ...
        M[:, :] = Gam[j]
        for i in range(j, N):
            if i > j:
                Pi = Phi[i]
                for a in range(nx):
                    for b in range(nu):
                        acc = 0.0
                        for e in range(nx):
                            acc += Pi[a, e] * M[e, b]
                        Mn[a, b] = acc
                M[:, :] = Mn
            for a in range(ny):
                for b in range(nu):
                    G[i * ny + a, j * nu + b] = M[out[a], b]
    return G


def shooting_sensitivities(x0, U, d, p, h, nsub, out, eps):
    """Single shooting along an input trajectory: the outputs and their Jacobian.

    From x0 with inputs U (N, nu) (plus the constant disturbance d on every input), returns the outputs
    Y (N, ny) after each period and G (N ny, N nu) with G[i ny + a, j nu + b] = d y_{i+1, a} / d u_{j, b}.
    Per period k the dynamics are linearised at (x_k, u_k) by forward differences of ``deriv``
    (A = df/dx, B = df/du, eps relative) and discretised as the RK4 step of that linear system:
    Phi_k = T^nsub, Gamma_k = (T^(nsub-1) + ... + I) S with T = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24,
    S = h (I + hA/2 + (hA)^2/6 + (hA)^3/24) B. This is the exact Jacobian of the RK4 step for a linear
    plant and a frozen-Jacobian approximation of it otherwise (Gauss-Newton needs no more); G follows by
    the forward sensitivity recursion (``input_sensitivities``). One loop per period, not a helper per stage:
    the same steps as numba-inlined helpers measured 5-40 % slower (arm to Van der Pol).
    """
    N, nu = U.shape
    nx, ny = x0.shape[0], out.shape[0]
    Phi = np.empty((N, nx, nx))
    Gam = np.empty((N, nx, nu))
    Y = np.empty((N, ny))
    k1, k2, k3, k4, tmp_x = np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx)
    x = x0.copy()
    up, f0, fp, xp = np.empty(nu), np.empty(nx), np.empty(nx), np.empty(nx)
    A, B, S, SG = np.empty((nx, nx)), np.empty((nx, nu)), np.empty((nx, nu)), np.empty((nx, nu))
    # P: the powers of hA; Q = I + hA/2 + (hA)^2/6 + (hA)^3/24
    P, T, Q, tmp = np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nx, nx))
    for k in range(N):
        for b in range(nu):
            up[b] = U[k, b] + d[b]
        deriv(x, up, p, f0)
        for i in range(nx):
            step = eps * max(1.0, abs(x[i]))
            xp[:] = x
            xp[i] += step
            deriv(xp, up, p, fp)
            for a in range(nx):
                A[a, i] = (fp[a] - f0[a]) / step
        for b in range(nu):
            step = eps * max(1.0, abs(up[b]))
            up[b] += step
            deriv(x, up, p, fp)
            up[b] -= step
            for a in range(nx):
                B[a, b] = (fp[a] - f0[a]) / step
        # T and Q from the powers of hA (1, 1/2, 1/6, 1/24 and 1, 1/2, 1/6, 1/24 shifted)
        for a in range(nx):
            for c in range(nx):
                P[a, c] = h * A[a, c]
                eye = 1.0 if a == c else 0.0
                T[a, c] = eye + P[a, c]
                Q[a, c] = eye + 0.5 * P[a, c]
        for m in range(2, 5):  # P = (hA)^m: T += P / m!, Q += P / (m + 1)!
            for a in range(nx):
                for c in range(nx):
                    acc = 0.0
                    for e in range(nx):
                        acc += P[a, e] * A[e, c]
                    tmp[a, c] = h * acc
            P[:, :] = tmp
            ct = 0.5 if m == 2 else (1.0 / 6.0 if m == 3 else 1.0 / 24.0)
            cq = 1.0 / 6.0 if m == 2 else (1.0 / 24.0 if m == 3 else 0.0)
            for a in range(nx):
                for c in range(nx):
                    T[a, c] += ct * P[a, c]
                    Q[a, c] += cq * P[a, c]
        for a in range(nx):
            for b in range(nu):
                acc = 0.0
                for e in range(nx):
                    acc += Q[a, e] * B[e, b]
                S[a, b] = h * acc
        # one period of nsub frozen substeps: Phi = T^nsub, Gamma = (T^(nsub-1) + ... + I) S
        Pk = Phi[k]
        Gk = Gam[k]
        Pk[:, :] = T
        Gk[:, :] = S
        for _ in range(nsub - 1):
            for a in range(nx):
                for b in range(nu):
                    acc = S[a, b]
                    for e in range(nx):
                        acc += T[a, e] * Gk[e, b]
                    SG[a, b] = acc
                for c in range(nx):
                    acc = 0.0
                    for e in range(nx):
                        acc += T[a, e] * Pk[e, c]
                    tmp[a, c] = acc
            Gk[:, :] = SG
            Pk[:, :] = tmp
        # the nominal step (full RK4 of the nonlinear plant); its first stage is f0, already evaluated
        rk4_advance(x, up, p, h, f0, k2, k3, k4, tmp_x)
        if nsub > 1:
            rk4_inplace(x, up, p, h, nsub - 1, k1, k2, k3, k4, tmp_x)
        for a in range(ny):
            Y[k, a] = x[out[a]]
    return Y, input_sensitivities(Phi, Gam, out)


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


def shooting(
    model: Model, x0: np.ndarray, U: np.ndarray, d: np.ndarray, eps: float = 1e-7
) -> tuple[np.ndarray, np.ndarray]:
    """Outputs Y (N, ny) of ``model`` along the inputs U (N, nu) + d from x0, and G = dY/dU (N ny, N nu)
    (``shooting_sensitivities`` compiled for the model's plant)."""
    return kernels_for(model.plant).shooting_sensitivities(
        x0, U, d, model.p_array, model.rk4_step, model.substeps, model.output_index, eps
    )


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

    def sensitivities(self, x: np.ndarray, U: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The agent's model's outputs along U + d from x and their Jacobian (``shooting``)."""
        return shooting(self.model, x, U, d)

    def _control(self, x: np.ndarray, r_preview: np.ndarray) -> np.ndarray:
        cfg, N, nu = self.cfg, self.cfg.horizon, self.task.nu
        d, phi = self.correction.update(x)
        cold = self.U is None
        if cold:  # first sample: linearise along the last input held
            U = np.tile(self.u_prev, (N, 1))
        else:  # shift by one sample, the last input repeated
            U = self.U
            U[:-1] = U[1:]
        r_ahead = r_preview[1 : N + 1]  # r(t+1..t+N)
        for _ in range(cfg.iterations):
            Y0, G = self.sensitivities(x, U, d)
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

"""The one DMC core every MPC agent uses: dynamic matrix, least-squares move, the constrained move (on the
box QP of ``agents.qp``), reference targets, and the fixed-model prediction vector of Eq. 4 (``FixedModelDMC``).

Notation (controllers-reconstruction.md, sections 1-2): N prediction horizon, n_moves control horizon,
nu inputs, ny outputs. ``S`` holds normalized step-response blocks, ``S[i]`` (ny x nu) = response
i + 1 samples after a unit step held from now. The dynamic matrix (Eq. 1) is block lower-triangular
Toeplitz, rows grouped by time (ny each), columns by move (nu each): ``A[i, j] = S[i - j]``. The move
minimises Eq. 2 with output weights W and move suppression lam (Eq. 3, with +lam I):

    du = (A' W A + Lambda)^-1 A' W E,    Lambda_k = lam_abs + lam_rel * mean_j diag(A' W A)_(j, k)

for the moves j of input k: the relative part keeps one setting sensible across plants and inputs whose
step coefficients differ by orders of magnitude (the reconstruction's lambda-scaling pitfall). Only the
first nu entries are applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.base import NumericalTrouble
from agents.qp import DIVERGENCE_LIMIT, DIVERGING, ILL_CONDITIONED, MOVE_TROUBLE, OK, QP_FAILED, box_qp
from nmpc_gym import validation

_OPTS = {"cache": True, "nogil": True}
MAX_CONDITION = 1e12  # beyond this the move is not trusted and the agent falls back


@njit(**_OPTS)
def dynamic_matrix(S, move_times):
    """The dynamic matrix A (N ny x n_moves nu) from step-response blocks S (N, ny, nu).

    Move j is made at sample ``move_times[j]`` and held until the next one: block (i, j) is
    S[i - move_times[j]] for i >= move_times[j], else 0. Consecutive moves (0, 1, ..., n_moves - 1) give the
    block lower-triangular Toeplitz matrix of Eq. 1; spread-out moves are input blocking.
    """
    N, ny, nu = S.shape
    n_moves = move_times.shape[0]
    A = np.zeros((N * ny, n_moves * nu))
    for j in range(n_moves):
        for i in range(move_times[j], N):
            A[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = S[i - move_times[j]]
    return A


@njit(**_OPTS)
def _normal_equations(A, w, nu, lam_abs, lam_rel):
    """(H = A' W A + Lambda, A' W) with W = diag(w) and Lambda = diag(lam_abs + lam_rel * m_k).

    m_k is the mean diagonal of A' W A over the moves of input k, so the relative part scales with
    each input's own step-response size (the arm's joints differ by more than 10x).
    """
    Aw = A * w[:, None]
    H = A.T @ Aw
    n = H.shape[0]
    n_moves = n // nu
    for k in range(nu):
        m = 0.0
        for j in range(n_moves):
            m += H[j * nu + k, j * nu + k]
        lam = lam_abs + lam_rel * m / n_moves
        for j in range(n_moves):
            H[j * nu + k, j * nu + k] += lam
    return H, Aw


@njit(**_OPTS)
def constrained_first_move(H, g, du, u_prev, u_max, n_moves):
    """The first nu moves of argmin 1/2 du'H du - g'du with all n_moves future inputs within +-u_max.

    ``du`` is the unconstrained solution H^-1 g; it is returned as is when the inputs it implies,
    u(t + j) = u_prev + du_0 + ... + du_j, respect the limits. Otherwise the QP is solved in the
    inputs v = u_prev + cumsum(du), where the limits are simple bounds. Returns (du_0, status) with
    status OK or QP_FAILED.
    """
    nu = u_prev.shape[0]
    n = du.shape[0]
    if not np.all(np.isfinite(du)):
        return np.zeros(nu), QP_FAILED
    u = np.empty(n)
    inside = True
    for j in range(n_moves):
        for k in range(nu):
            prev = u_prev[k] if j == 0 else u[(j - 1) * nu + k]
            u[j * nu + k] = prev + du[j * nu + k]
            if abs(u[j * nu + k]) > u_max[k]:
                inside = False
    if inside:
        return du[:nu].copy(), OK
    Dinv = np.zeros((n, n))  # du = Dinv v - c: block differencing of the inputs
    c = np.zeros(n)
    c[:nu] = u_prev
    lo = np.empty(n)
    hi = np.empty(n)
    for j in range(n_moves):
        for k in range(nu):
            Dinv[j * nu + k, j * nu + k] = 1.0
            if j > 0:
                Dinv[j * nu + k, (j - 1) * nu + k] = -1.0
            lo[j * nu + k] = -u_max[k]
            hi[j * nu + k] = u_max[k]
    v, ok = box_qp(Dinv.T @ H @ Dinv, Dinv.T @ (g + H @ c), lo, hi, u)
    if not ok or not np.all(np.isfinite(v)):
        return np.zeros(nu), QP_FAILED
    return v[:nu] - u_prev, OK


@njit(**_OPTS)
def solve_move(S, move_times, w, lam_abs, lam_rel, E, u_prev, u_max, max_cond):
    """Adaptive case: the first move (nu,) for step responses S and predicted errors E (N ny,).

    Returns (du_0, status): ILL_CONDITIONED when the normal matrix is ill-conditioned or non-finite,
    QP_FAILED when the box-constrained QP did not converge, else OK.
    """
    nu = S.shape[2]
    A = dynamic_matrix(S, move_times)
    H, Aw = _normal_equations(A, w, nu, lam_abs, lam_rel)
    if not np.all(np.isfinite(H)) or np.linalg.cond(H) > max_cond:
        return np.zeros(nu), ILL_CONDITIONED
    g = Aw.T @ E
    du = np.linalg.solve(H, g)
    if not np.all(np.isfinite(du)):
        return np.zeros(nu), ILL_CONDITIONED
    return constrained_first_move(H, g, du, u_prev, u_max, move_times.shape[0])


@njit(**_OPTS)
def fd_step_responses(Y, delta):
    """Step responses S (N, ny, nu) from rollouts Y (1 + nu, N, ny): row 0 free, row 1 + k input k stepped."""
    nu = Y.shape[0] - 1
    N, ny = Y.shape[1], Y.shape[2]
    S = np.empty((N, ny, nu))
    for i in range(N):
        for j in range(ny):
            for k in range(nu):
                S[i, j, k] = (Y[1 + k, i, j] - Y[0, i, j]) / delta
    return S


@njit(**_OPTS)
def adaptive_move(free, S, r_hat, phi, move_times, w, lam_abs, lam_rel, u_prev, u_max):
    """One adaptive DMC step: (v, y_hat(t+1|t), status) for manipulated variables v within +-v_max,
    with moves at samples ``move_times``.

    From the free response (N, ny), step responses S (N, ny, nv), targets r_hat (N, ny) and the model
    correction over the horizon phi (N, ny); status is a key of MOVE_TROUBLE or OK.
    """
    N, ny, nu = S.shape
    if not (np.all(np.isfinite(free)) and np.all(np.isfinite(S))) or np.abs(free).max() > DIVERGENCE_LIMIT:
        return u_prev.copy(), free[0].copy(), DIVERGING
    E = np.empty(N * ny)
    for i in range(N):
        for j in range(ny):
            E[i * ny + j] = r_hat[i, j] - free[i, j] - phi[i, j]
    du, status = solve_move(S, move_times, w, lam_abs, lam_rel, E, u_prev, u_max, MAX_CONDITION)
    if status != OK:
        return u_prev.copy(), free[0].copy(), status
    u = np.minimum(np.maximum(u_prev + du, -u_max), u_max)
    return u, free[0] + S[0] @ (u - u_prev), OK


class FixedMove:
    """Fixed-model case: H, A'W and the full gain H^-1 A'W precomputed once from S (N, ny, nu)."""

    def __init__(self, S: np.ndarray, n_moves: int, w: np.ndarray, lam_abs: float, lam_rel: float) -> None:
        A = dynamic_matrix(S, np.arange(n_moves))
        self.H, Aw = _normal_equations(A, w, S.shape[2], lam_abs, lam_rel)
        cond = np.linalg.cond(self.H)
        if not np.isfinite(cond) or cond > MAX_CONDITION:
            raise ValueError(f"the DMC normal matrix is ill-conditioned (cond = {cond:.3g}); increase lam")
        self.AwT = np.ascontiguousarray(Aw.T)
        self.G = np.linalg.solve(self.H, self.AwT)
        self.n_moves = n_moves

    def first_move(self, E: np.ndarray, u_prev: np.ndarray, u_max: np.ndarray) -> np.ndarray:
        du, status = constrained_first_move(self.H, self.AwT @ E, self.G @ E, u_prev, u_max, self.n_moves)
        if status != OK:
            raise NumericalTrouble(MOVE_TROUBLE[status])
        return du


@dataclass(frozen=True)
class DMCTuning:
    """The tuning every DMC law shares (composed into the agents' configs).

    Attributes:
        horizon: prediction horizon N [samples].
        control_horizon: number of future moves n_moves (<= N).
        lam: absolute move suppression; lam_rel: suppression relative to mean(diag(A'WA)) per input.
        use_preview: use the previewed reference trajectory (the "tracking enhancement"); False repeats
            the current reference over the horizon.
    """

    horizon: int = 20
    control_horizon: int = 2
    lam: float = 0.0
    lam_rel: float = 0.01
    use_preview: bool = True

    def __post_init__(self) -> None:
        N = validation.integer("horizon", self.horizon, minimum=1)
        n_moves = validation.integer("control_horizon", self.control_horizon, minimum=1)
        if n_moves > N:
            raise ValueError(f"control_horizon = {n_moves} must not exceed horizon = {N}")
        object.__setattr__(self, "lam", validation.real("lam", self.lam, nonneg=True))
        object.__setattr__(self, "lam_rel", validation.real("lam_rel", self.lam_rel, nonneg=True))
        validation.boolean("use_preview", self.use_preview)

    @property
    def move_times(self) -> np.ndarray:
        """The samples of the control horizon's moves: 0, 1, ..., n_moves - 1."""
        return np.arange(self.control_horizon, dtype=np.int64)


def targets(r_preview: np.ndarray, N: int, use_preview: bool) -> np.ndarray:
    """Future references r(t+1..t+N) (N, ny) from the observation's preview (preview + 1, ny).

    With ``use_preview`` (the reconstruction's "tracking enhancement") the previewed trajectory is used,
    the last previewed sample held beyond the preview; without it, the current reference is repeated.
    """
    if not use_preview or r_preview.shape[0] == 1:
        return np.repeat(r_preview[:1], N, axis=0)
    if r_preview.shape[0] > N:
        return r_preview[1 : N + 1]
    return np.concatenate([r_preview[1:], np.repeat(r_preview[-1:], N + 1 - r_preview.shape[0], axis=0)])


# -- fixed-model DMC: the prediction vector of Eq. 4 ----------------------------------------------------
@njit(**_OPTS)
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


@njit(**_OPTS)
def _add_move(pred, a, dv):
    """pred += a @ dv for a (P, ny, nv): the effect of the move actually made (Eq. 4)."""
    P, ny, nv = a.shape
    for i in range(P):
        for j in range(ny):
            acc = 0.0
            for k in range(nv):
                acc += a[i, j, k] * dv[k]
            pred[i, j] += acc


class FixedModelDMC:
    """Classic DMC over a fixed step-response model a (P, ny, nv), a[0] = 0, with Eq. 4 bookkeeping.

    At each sample the stored prediction vector is shifted one step (last element held), corrected by
    phi = y_m - y_hat_1 (Eq. 5, added to all elements) and, after the move, updated by a * dv. With a
    model longer than the episode plus the horizon this is exact superposition for a linear plant
    (the tests use it to check nMPC == linear DMC).
    """

    def __init__(self, a: np.ndarray, tuning: DMCTuning, w: np.ndarray) -> None:
        P = a.shape[0]
        if P <= tuning.horizon:
            raise ValueError(f"model_horizon = {P - 1} must be >= the prediction horizon = {tuning.horizon}")
        self.a = np.ascontiguousarray(a)
        self.tuning = tuning
        self.law = FixedMove(
            a[1 : tuning.horizon + 1], tuning.control_horizon, np.tile(w, tuning.horizon), tuning.lam, tuning.lam_rel
        )
        self.pred: np.ndarray | None = None

    def reset(self) -> None:
        self.pred = None

    def move(self, y_m: np.ndarray, r_preview: np.ndarray, v_prev: np.ndarray, v_max: np.ndarray) -> np.ndarray:
        """Shift, correct (Eq. 5) and return the first move for measured output y_m.

        The manipulated variables v stay within +-v_max over the control horizon.
        """
        if self.pred is None:
            self.pred = np.tile(y_m, (self.a.shape[0], 1))  # at rest at the measured output
        else:
            _shift_and_correct(self.pred, y_m)
        N = self.tuning.horizon
        E = (targets(r_preview, N, self.tuning.use_preview) - self.pred[1 : N + 1]).reshape(-1)
        return self.law.first_move(E, v_prev, v_max)

    def apply(self, dv: np.ndarray) -> None:
        """Add the effect of the move actually made (Eq. 4)."""
        _add_move(self.pred, self.a, dv)

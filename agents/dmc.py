"""The one DMC core every MPC agent uses: dynamic matrix, least-squares move, reference targets.

Notation (controllers-reconstruction.md, sections 1-2): N prediction horizon, n_u control horizon,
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

_OPTS = {"cache": True, "nogil": True}
MAX_CONDITION = 1e12  # beyond this the move is not trusted and the agent falls back
DIVERGENCE_LIMIT = 1e6  # |predicted output| beyond this is treated as a diverging prediction
MOVE_TROUBLE = {1: "diverging prediction", 2: "ill-conditioned dynamic matrix"}  # adaptive_move status


@njit(**_OPTS)
def dynamic_matrix(S, n_u):
    """Block lower-triangular Toeplitz A (N ny x n_u nu) from step-response blocks S (N, ny, nu)."""
    N, ny, nu = S.shape
    A = np.zeros((N * ny, n_u * nu))
    for j in range(n_u):
        for i in range(j, N):
            A[i * ny:(i + 1) * ny, j * nu:(j + 1) * nu] = S[i - j]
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
    n_u = n // nu
    for k in range(nu):
        m = 0.0
        for j in range(n_u):
            m += H[j * nu + k, j * nu + k]
        lam = lam_abs + lam_rel * m / n_u
        for j in range(n_u):
            H[j * nu + k, j * nu + k] += lam
    return H, Aw


@njit(**_OPTS)
def box_qp(H, g, lo, hi, x0):
    """argmin 1/2 x'Hx - g'x subject to lo <= x <= hi (H symmetric positive definite).

    Primal active-set method from the feasible start x0; exact in a few iterations for the handful
    of variables of a DMC move (at most 3 n + 10 iterations are allowed).
    """
    n = g.shape[0]
    x = np.minimum(np.maximum(x0, lo), hi)
    fixed = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        fixed[i] = x[i] <= lo[i] or x[i] >= hi[i]
    for _ in range(3 * n + 10):
        grad = H @ x - g
        free = np.where(~fixed)[0]
        p = np.zeros(n)
        if free.shape[0] > 0:
            Hf = np.empty((free.shape[0], free.shape[0]))
            gf = np.empty(free.shape[0])
            for a in range(free.shape[0]):
                gf[a] = -grad[free[a]]
                for b in range(free.shape[0]):
                    Hf[a, b] = H[free[a], free[b]]
            pf = np.linalg.solve(Hf, gf)
            for a in range(free.shape[0]):
                p[free[a]] = pf[a]
        if np.abs(p).max() <= 1e-12 * (1.0 + np.abs(x).max()):
            # KKT: a variable at its lower bound needs grad >= 0, at its upper bound grad <= 0
            worst, k = 0.0, -1
            for i in range(n):
                if fixed[i]:
                    mu = grad[i] if x[i] <= lo[i] else -grad[i]
                    if mu < worst:
                        worst, k = mu, i
            if k < 0:
                return x, True
            fixed[k] = False
            continue
        alpha, k = 1.0, -1
        for i in range(n):
            if not fixed[i] and p[i] != 0.0:
                bound = lo[i] if p[i] < 0.0 else hi[i]
                step = (bound - x[i]) / p[i]
                if step < alpha:
                    alpha, k = step, i
        x = x + alpha * p
        if k >= 0:
            x[k] = lo[k] if p[k] < 0.0 else hi[k]
            fixed[k] = True
    return x, False


@njit(**_OPTS)
def constrained_first_move(H, g, du, u_prev, u_max, n_u):
    """The first nu moves of argmin 1/2 du'H du - g'du with all n_u future inputs within +-u_max.

    ``du`` is the unconstrained solution H^-1 g; it is returned as is when the inputs it implies,
    u(t + j) = u_prev + du_0 + ... + du_j, respect the limits. Otherwise the QP is solved in the
    inputs v = u_prev + cumsum(du), where the limits are simple bounds. Returns (du_0, ok).
    """
    nu = u_prev.shape[0]
    n = du.shape[0]
    u = np.empty(n)
    inside = True
    for j in range(n_u):
        for k in range(nu):
            prev = u_prev[k] if j == 0 else u[(j - 1) * nu + k]
            u[j * nu + k] = prev + du[j * nu + k]
            if abs(u[j * nu + k]) > u_max[k]:
                inside = False
    if inside:
        return du[:nu].copy(), True
    Dinv = np.zeros((n, n))  # du = Dinv v - c: block differencing of the inputs
    c = np.zeros(n)
    c[:nu] = u_prev
    lo = np.empty(n)
    hi = np.empty(n)
    for j in range(n_u):
        for k in range(nu):
            Dinv[j * nu + k, j * nu + k] = 1.0
            if j > 0:
                Dinv[j * nu + k, (j - 1) * nu + k] = -1.0
            lo[j * nu + k] = -u_max[k]
            hi[j * nu + k] = u_max[k]
    v, ok = box_qp(Dinv.T @ H @ Dinv, Dinv.T @ (g + H @ c), lo, hi, u)
    if not ok or not np.all(np.isfinite(v)):
        return np.zeros(nu), False
    return v[:nu] - u_prev, True


@njit(**_OPTS)
def first_moves(S, n_u, w, lam_abs, lam_rel, E, u_prev, u_max, max_cond):
    """Adaptive case: the first nu moves for step responses S and predicted errors E (N ny,).

    Returns (du_0, ok); ok is False when the normal matrix is ill-conditioned or non-finite.
    """
    nu = S.shape[2]
    A = dynamic_matrix(S, n_u)
    H, Aw = _normal_equations(A, w, nu, lam_abs, lam_rel)
    if not np.all(np.isfinite(H)) or np.linalg.cond(H) > max_cond:
        return np.zeros(nu), False
    g = Aw.T @ E
    du = np.linalg.solve(H, g)
    if not np.all(np.isfinite(du)):
        return np.zeros(nu), False
    return constrained_first_move(H, g, du, u_prev, u_max, n_u)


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
def adaptive_move(free, S, r_hat, phi, n_u, w, lam_abs, lam_rel, u_prev, u_max):
    """One adaptive DMC step: (v, y_hat(t+1|t), status) for manipulated variables v within +-v_max.

    From the free response (N, ny), step responses S (N, ny, nv), targets r_hat (N, ny) and the model
    correction over the horizon phi (N, ny); status 0 = ok, 1 = diverging prediction, 2 = ill-conditioned.
    """
    N, ny, nu = S.shape
    if not (np.all(np.isfinite(free)) and np.all(np.isfinite(S))) or np.abs(free).max() > DIVERGENCE_LIMIT:
        return u_prev.copy(), free[0].copy(), 1
    E = np.empty(N * ny)
    for i in range(N):
        for j in range(ny):
            E[i * ny + j] = r_hat[i, j] - free[i, j] - phi[i, j]
    du, ok = first_moves(S, n_u, w, lam_abs, lam_rel, E, u_prev, u_max, MAX_CONDITION)
    if not ok:
        return u_prev.copy(), free[0].copy(), 2
    u = np.minimum(np.maximum(u_prev + du, -u_max), u_max)
    return u, free[0] + S[0] @ (u - u_prev), 0


class FixedMove:
    """Fixed-model case: H, A'W and the full gain H^-1 A'W precomputed once from S (N, ny, nu)."""

    def __init__(self, S: np.ndarray, n_u: int, w: np.ndarray, lam_abs: float, lam_rel: float) -> None:
        A = dynamic_matrix(S, n_u)
        self.H, Aw = _normal_equations(A, w, S.shape[2], lam_abs, lam_rel)
        cond = np.linalg.cond(self.H)
        if not np.isfinite(cond) or cond > MAX_CONDITION:
            raise ValueError(f"the DMC normal matrix is ill-conditioned (cond = {cond:.3g}); increase lam")
        self.AwT = np.ascontiguousarray(Aw.T)
        self.G = np.linalg.solve(self.H, self.AwT)
        self.n_u = n_u

    def first_move(self, E: np.ndarray, u_prev: np.ndarray, u_max: np.ndarray) -> np.ndarray:
        du, ok = constrained_first_move(self.H, self.AwT @ E, self.G @ E, u_prev, u_max, self.n_u)
        if not ok:
            raise NumericalTrouble("constrained DMC move did not converge")
        return du


@dataclass(frozen=True)
class Horizons:
    """Prediction horizon N, control horizon n_u and move suppression of a DMC law."""

    N: int
    n_u: int
    lam_abs: float
    lam_rel: float

    def __post_init__(self) -> None:
        for name in ("N", "n_u"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if self.n_u > self.N:
            raise ValueError(f"control horizon n_u = {self.n_u} must not exceed the prediction horizon N = {self.N}")
        for name, option in (("lam_abs", "lam"), ("lam_rel", "lam_rel")):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{option} must be a finite number >= 0, got {v!r}")


def targets(R: np.ndarray, N: int, use_preview: bool) -> np.ndarray:
    """Future references r(t+1..t+N) (N, ny) from the observation's preview.

    With ``use_preview`` (the reconstruction's "tracking enhancement") the previewed trajectory is used,
    the last previewed sample held beyond the preview; without it, the current reference is repeated.
    """
    if not use_preview or R.shape[0] == 1:
        return np.repeat(R[:1], N, axis=0)
    if R.shape[0] > N:
        return R[1:N + 1]
    return np.concatenate([R[1:], np.repeat(R[-1:], N + 1 - R.shape[0], axis=0)])

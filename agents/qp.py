"""The box-constrained QP every MPC agent solves, and the status codes of the compiled moves.

``box_qp`` minimises 1/2 x'Hx - g'x subject to lo <= x <= hi (H symmetric positive definite): the DMC
core's constrained move (``agents.dmc_core``) and gnmpc's Gauss-Newton step (``agents.gnmpc``) both call it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = {"cache": True, "nogil": True}
DIVERGENCE_LIMIT = 1e6  # |predicted output| beyond this is treated as a diverging prediction
# status codes of the compiled moves and their reasons in last_info["fallback"]
OK, DIVERGING, ILL_CONDITIONED, QP_FAILED = 0, 1, 2, 3
MOVE_TROUBLE = {
    DIVERGING: "diverging prediction",
    ILL_CONDITIONED: "ill-conditioned dynamic matrix",
    QP_FAILED: "box-constrained QP did not converge",
}


@njit(**_OPTS)
def _kkt(H, g, lo, hi, x, state):
    """Whether x solves the box QP with the active bounds ``state`` (-1 lo, +1 hi, 0 free), up to rounding."""
    grad = H @ x - g
    tol = 1e-12 * (1.0 + np.abs(g).max())
    for i in range(x.shape[0]):
        if x[i] < lo[i] - tol or x[i] > hi[i] + tol:
            return False
        if (state[i] == 1 and grad[i] > tol) or (state[i] == -1 and grad[i] < -tol):
            return False
    return True


@njit(**_OPTS)
def _primal_dual_active_set(H, g, lo, hi, x0, max_iter):
    """The primal-dual active-set method of Hintermueller, Ito and Kunisch (2003) for the box QP.

    Guesses the active bounds from x + mu (mu = g - Hx, the multiplier estimate), solves the free
    variables with the others at their bounds, and stops as soon as the result satisfies the KKT
    conditions: one or two solves from a warm start even when many bounds are active (the primal method
    changes one bound per solve). Returns (x, converged).
    """
    n = g.shape[0]
    x = np.minimum(np.maximum(x0, lo), hi)
    state = np.zeros(n, dtype=np.int64)  # -1 at lo, +1 at hi, 0 free
    for _ in range(max_iter):
        mu = g - H @ x
        for i in range(n):
            z = x[i] + mu[i]
            state[i] = 1 if z > hi[i] else (-1 if z < lo[i] else 0)
        free = np.where(state == 0)[0]
        xn = np.empty(n)
        for i in range(n):
            xn[i] = hi[i] if state[i] == 1 else lo[i]
        nf = free.shape[0]
        if nf > 0:
            Hf = np.empty((nf, nf))
            rhs = np.empty(nf)
            for a in range(nf):
                acc = g[free[a]]
                for i in range(n):
                    if state[i] != 0:
                        acc -= H[free[a], i] * xn[i]
                rhs[a] = acc
                for b in range(nf):
                    Hf[a, b] = H[free[a], free[b]]
            xf = np.linalg.solve(Hf, rhs)
            for a in range(nf):
                xn[free[a]] = xf[a]
        x = xn
        if _kkt(H, g, lo, hi, x, state):
            return x, True
    return np.minimum(np.maximum(x, lo), hi), False


@njit(**_OPTS)
def box_qp(H, g, lo, hi, x0):
    """argmin 1/2 x'Hx - g'x subject to lo <= x <= hi (H symmetric positive definite).

    Primal active-set method from the feasible start x0 (warm start: the variables at their bounds
    start fixed): minimise over the free variables, fix a bound that blocks the step, and after a full
    step free the bound with the most negative multiplier; at most 3 n + 10 iterations are allowed.
    With more than 8 variables (gnmpc, the arm's limits plan, long control horizons) the primal-dual
    active-set method runs first, from x0, and the primal method only finishes what it did not.
    """
    n = g.shape[0]
    x = np.minimum(np.maximum(x0, lo), hi)
    if not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
        return x, False  # NaN gradients would pass every KKT test below
    if n > 8:  # many variables (gnmpc's full control horizon): try the primal-dual active set first
        xp, ok = _primal_dual_active_set(H, g, lo, hi, x, 20)
        if ok:
            return xp, True
        x = np.minimum(np.maximum(xp, lo), hi)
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
        if np.abs(p).max() > 1e-12 * (1.0 + np.abs(x).max()):
            alpha, k = 1.0, -1
            for i in range(n):
                if not fixed[i] and p[i] != 0.0:
                    bound = lo[i] if p[i] < 0.0 else hi[i]
                    step = (bound - x[i]) / p[i]
                    if step < alpha:
                        alpha, k = step, i
            x = x + alpha * p
            if k >= 0:  # a bound blocked the step: fix it and minimise again
                x[k] = lo[k] if p[k] < 0.0 else hi[k]
                fixed[k] = True
                continue
            grad = H @ x - g  # a full step: x minimises over the free variables
        # KKT: a variable at its lower bound needs grad >= 0, at its upper bound grad <= 0 (up to rounding)
        worst, k = -1e-12 * (1.0 + np.abs(g).max()), -1
        for i in range(n):
            if fixed[i]:
                mu = grad[i] if x[i] <= lo[i] else -grad[i]
                if mu < worst:
                    worst, k = mu, i
        if k < 0:
            return x, True
        fixed[k] = False
    return x, False

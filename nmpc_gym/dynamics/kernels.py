"""Compiled closed-form dynamics of the three plants and their RK4 rollouts (numba).

One set of kernels serves every plant, selected by the integer ``kind`` of its params class
(see ``params.py``), so the integrator and the batched rollouts are written once. ``p`` is the
params vector from ``PlantParams.to_array()``. These kernels are the plant of truth for the pendulum
and Van der Pol envs, and the fast prediction model for every plant (the arm's plant of truth is
Pinocchio, ``arm.PinocchioArm``; tests cross-check the two).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nmpc_gym.dynamics.params import KIND_PENDULUM, KIND_VANDERPOL

_OPTS = {"cache": True, "fastmath": False, "nogil": True}


@njit(**_OPTS)
def arm_mcg(q, dq, p):
    """M(q), C(q, dq) (so that the Coriolis/centrifugal torque is C @ dq) and g(q) of the 2-link arm."""
    m1, m2, l1, lc1, lc2, I1, I2, g = p[0], p[1], p[2], p[4], p[5], p[6], p[7], p[8]
    a = I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2)
    b = m2 * l1 * lc2
    d = I2 + m2 * lc2 * lc2
    c2 = np.cos(q[1])
    s2 = np.sin(q[1])
    M = np.empty((2, 2))
    M[0, 0] = a + 2.0 * b * c2
    M[0, 1] = d + b * c2
    M[1, 0] = d + b * c2
    M[1, 1] = d
    C = np.empty((2, 2))
    C[0, 0] = -b * s2 * dq[1]
    C[0, 1] = -b * s2 * (dq[0] + dq[1])
    C[1, 0] = b * s2 * dq[0]
    C[1, 1] = 0.0
    G = np.empty(2)
    c12 = np.cos(q[0] + q[1])
    G[0] = (m1 * lc1 + m2 * l1) * g * np.cos(q[0]) + m2 * lc2 * g * c12
    G[1] = m2 * lc2 * g * c12
    return M, C, G


@njit(**_OPTS)
def deriv_into(kind, x, u, p, out):
    """Continuous-time dynamics: writes dx/dt = f(x, u; p) into ``out`` (no allocation)."""
    if kind == KIND_PENDULUM:
        m, l, b, g = p[0], p[1], p[2], p[3]
        out[0] = x[1]
        out[1] = (u[0] + m * g * l * np.sin(x[0]) - b * x[1]) / (m * l * l)
    elif kind == KIND_VANDERPOL:
        out[0] = x[1]
        out[1] = p[0] * (1.0 - x[0] * x[0]) * x[1] - x[0] + u[0]
    else:
        m1, m2, l1, lc1, lc2, I1, I2, g = p[0], p[1], p[2], p[4], p[5], p[6], p[7], p[8]
        q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
        bb = m2 * l1 * lc2
        d = I2 + m2 * lc2 * lc2
        c2 = np.cos(q2)
        s2 = np.sin(q2)
        m11 = I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2) + 2.0 * bb * c2
        m12 = d + bb * c2
        c12 = np.cos(q1 + q2)
        g2 = m2 * lc2 * g * c12
        g1 = (m1 * lc1 + m2 * l1) * g * np.cos(q1) + g2
        eps = p[13]
        rhs0 = u[0] + bb * s2 * v2 * (2.0 * v1 + v2) - g1 - p[9] * v1 - p[11] * np.tanh(v1 / eps)
        rhs1 = u[1] - bb * s2 * v1 * v1 - g2 - p[10] * v2 - p[12] * np.tanh(v2 / eps)
        det = m11 * d - m12 * m12
        out[0] = v1
        out[1] = v2
        out[2] = (d * rhs0 - m12 * rhs1) / det
        out[3] = (m11 * rhs1 - m12 * rhs0) / det


@njit(**_OPTS)
def deriv(kind, x, u, p):
    """Continuous-time dynamics dx/dt = f(x, u; p) as a new array."""
    out = np.empty_like(x)
    deriv_into(kind, x, u, p, out)
    return out


@njit(**_OPTS)
def _rk4_inplace(kind, x, u, p, h, nsub, k1, k2, k3, k4, tmp):
    n = x.shape[0]
    for _ in range(nsub):
        deriv_into(kind, x, u, p, k1)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k1[i]
        deriv_into(kind, tmp, u, p, k2)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k2[i]
        deriv_into(kind, tmp, u, p, k3)
        for i in range(n):
            tmp[i] = x[i] + h * k3[i]
        deriv_into(kind, tmp, u, p, k4)
        for i in range(n):
            x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(**_OPTS)
def rk4(kind, x, u, p, h, nsub):
    """``nsub`` classical RK4 steps of size ``h`` with the input held (zero-order hold); a new array."""
    n = x.shape[0]
    s = np.empty((5, n))
    out = x.copy()
    _rk4_inplace(kind, out, u, p, h, nsub, s[0], s[1], s[2], s[3], s[4])
    return out


@njit(**_OPTS)
def rollout_outputs(kind, x0, U, p, h, nsub, nsteps, out_idx):
    """Outputs of ``len(U)`` constant-input rollouts from one state: shape (B, nsteps, ny).

    ``U[b]`` is held for all ``nsteps`` control periods of rollout ``b``; entry ``[b, k]`` is the
    output after ``k + 1`` periods. Non-finite values propagate (callers check).
    """
    B = U.shape[0]
    n = x0.shape[0]
    ny = out_idx.shape[0]
    Y = np.empty((B, nsteps, ny))
    s = np.empty((6, n))
    x = s[5]
    for bi in range(B):
        x[:] = x0
        u = U[bi]
        for k in range(nsteps):
            _rk4_inplace(kind, x, u, p, h, nsub, s[0], s[1], s[2], s[3], s[4])
            for j in range(ny):
                Y[bi, k, j] = x[out_idx[j]]
    return Y


@njit(**_OPTS)
def input_gain(kind, x, p):
    """B(x) in y'' = a(x) + B(x) u for these second-order plants (ny x nu)."""
    if kind == KIND_PENDULUM:
        out = np.empty((1, 1))
        out[0, 0] = 1.0 / (p[0] * p[1] * p[1])
        return out
    if kind == KIND_VANDERPOL:
        return np.ones((1, 1))
    M, _, _ = arm_mcg(x[:2], x[2:], p)
    return np.linalg.inv(M)


@njit(**_OPTS)
def static_input(kind, y, p):
    """The input that holds the plant at rest with output y (gravity torque; x for Van der Pol)."""
    if kind == KIND_PENDULUM:
        out = np.empty(1)
        out[0] = -p[0] * p[3] * p[1] * np.sin(y[0])
        return out
    if kind == KIND_VANDERPOL:
        return y.copy()
    _, _, G = arm_mcg(y, np.zeros(2), p)
    return G



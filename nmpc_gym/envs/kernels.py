"""The batched tracking env's compiled kernels: one control period of every env of a batch (``batch_step``) and
the observations (``observe_row``, ``observe_rows``).

Templates compiled per plant by ``nmpc_gym.dynamics.integrators.specialise`` (on the dynamics' RK4);
``nmpc_gym.envs.vector.TrackingVectorEnv`` steps with them (``kernels_for(plant)``).
"""

from __future__ import annotations

import types

import numpy as np

from nmpc_gym.dynamics import PlantDefinition
from nmpc_gym.dynamics.integrators import rk4_inplace, specialise

# templates compiled per plant (``kernels_for``); the row helpers are shared with the rig step (nmpc_gym.envs.rig)
KERNELS = ("saturate_row", "settle_row", "row_cost", "observe_row", "batch_step", "observe_rows")
INLINED = ("saturate_row", "settle_row", "row_cost", "observe_row")


def saturate_row(U, i, u_max, u):
    """u := env i's action ``U[i]`` saturated at +-u_max; returns whether any input saturated."""
    s = False
    for j in range(u.shape[0]):
        v = U[i, j]
        if v > u_max[j]:
            v, s = u_max[j], True
        elif v < -u_max[j]:
            v, s = -u_max[j], True
        u[j] = v
    return s


def settle_row(x, x_limit):
    """Whether the state (the first ``len(x_limit)`` entries of x) is out of bounds or non-finite; if so it is
    clipped into the bounds in place, NaN to 0."""
    n = x_limit.shape[0]
    bad = False
    for j in range(n):
        if not (abs(x[j]) <= x_limit[j]):  # also true for NaN
            bad = True
    if bad:
        for j in range(n):
            v = x[j]
            if np.isnan(v):
                v = 0.0
            if v > x_limit[j]:
                v = x_limit[j]
            elif v < -x_limit[j]:
                v = -x_limit[j]
            x[j] = v
    return bad


def row_cost(x, u, ref, i, k, out_idx, Q, R):
    """The stage cost of state x and input u against env i's reference at period k."""
    ny = out_idx.shape[0]
    c = 0.0
    for j in range(ny):
        e = x[out_idx[j]] - ref[i, k * ny + j]
        c += Q[j] * e * e
    for j in range(u.shape[0]):
        c += R[j] * u[j] * u[j]
    return c


def batch_step(
    X,
    U,
    P,
    h,
    nsub,
    K,
    n_steps,
    ref,
    out_idx,
    Q,
    R,
    x_limit,
    u_max,
    dist,
    k_dist,
    delay,
    frac,
    U_hist,
    active,
    Z,
    sigma,
    noisy,
    obs,
    y,
    cost,
    sat,
    div,
    trunc,
):
    """One control period of every active env of a batch: the tracking env's step and observation, compiled.

    Per env i (rows of X, P, ref, U_hist, Z, obs, y; entries of K and the flags): the action ``U[i]``
    saturated at ``u_max``, plus ``dist[i]`` from period ``k_dist`` on, held over ``nsub`` RK4 steps of size h
    with the params ``P[i]``, in place on ``X[i]``; with ``delay >= 0`` (a latency of ``delay + frac``
    sub-steps, 0 <= frac < 1: ``nmpc_gym.envs.base.latency_substeps``) sub-step s of the episode applies the
    input computed at period (s - delay) // nsub (zero before the first one), kept in the ring ``U_hist[i]``
    (``delay // nsub + 2`` periods: the oldest one read is that of the split below), except that with
    frac > 0 a sub-step with s - delay >= 0 a multiple of nsub is split at the switching instant: an RK4 step
    of frac * h with the input of the period before (zero before the first one), then one of (1 - frac) * h
    with the new one. Then the period counter ``K[i]`` advances and ``cost[i]`` (the stage
    cost at the new time against ``ref[i]``, the flattened reference table), ``sat[i]`` (any input
    saturated), ``div[i]`` (state out of bounds or non-finite: it is then clipped into the bounds, NaN to 0)
    and ``trunc[i]`` (K >= n_steps) are written, and the observation (``observe_row``). The same arithmetic
    as the single env (``TrackingEnv.step``), so a batch reproduces it bit for bit. Rows are copied into
    scratch vectors rather than viewed (a view per env and step costs more than a cheap plant's RK4).
    """
    N, n = X.shape
    nu = U.shape[1]
    m = U_hist.shape[1]
    k1, k2, k3, k4, tmp, x = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    p = np.empty(P.shape[1])
    u, ua = np.empty(nu), np.empty(nu)
    for i in range(N):
        if not active[i]:
            continue
        s = saturate_row(U, i, u_max, u)
        for j in range(n):
            x[j] = X[i, j]
        for j in range(p.shape[0]):
            p[j] = P[i, j]
        k = K[i]
        disturbed = k >= k_dist
        if delay < 0:  # no latency
            for j in range(nu):
                ua[j] = u[j] + dist[i, j] if disturbed else u[j]
            rk4_inplace(x, ua, p, h, nsub, k1, k2, k3, k4, tmp)
        else:  # the input applied at each sub-step (the single env's pending inputs, for a constant latency)
            for j in range(nu):
                U_hist[i, k % m, j] = u[j]
            for sub in range(nsub):
                g = k * nsub + sub - delay
                if frac > 0.0 and g >= 0 and g % nsub == 0:  # the input of period g // nsub applies after frac h
                    for j in range(nu):
                        held = U_hist[i, (g // nsub - 1) % m, j] if g >= nsub else 0.0
                        ua[j] = held + dist[i, j] if disturbed else held + 0.0
                    rk4_inplace(x, ua, p, frac * h, 1, k1, k2, k3, k4, tmp)
                    for j in range(nu):
                        held = U_hist[i, (g // nsub) % m, j]
                        ua[j] = held + dist[i, j] if disturbed else held + 0.0
                    rk4_inplace(x, ua, p, (1.0 - frac) * h, 1, k1, k2, k3, k4, tmp)
                    continue
                for j in range(nu):
                    held = U_hist[i, (g // nsub) % m, j] if g >= 0 else 0.0
                    ua[j] = held + dist[i, j] if disturbed else held + 0.0
                rk4_inplace(x, ua, p, h, 1, k1, k2, k3, k4, tmp)
        k += 1
        K[i] = k
        bad = settle_row(x, x_limit)
        for j in range(n):
            X[i, j] = x[j]
        c = row_cost(x, u, ref, i, k, out_idx, Q, R)
        cost[i] = c
        sat[i] = s
        div[i] = bad
        trunc[i] = k >= n_steps
        observe_row(i, X, Z, sigma, noisy, x_limit, ref, k, out_idx, obs, y)


def observe_row(i, X, Z, sigma, noisy, x_limit, ref, k, out_idx, obs, y):
    """Env i's observation at period k into ``obs[i]``: its state, measured with noise ``sigma Z[i]`` (clipped
    to the state limits) when ``noisy``, then the reference preview; ``y[i]``: the measured outputs."""
    nx = X.shape[1]
    ny = out_idx.shape[0]
    for j in range(nx):
        v = X[i, j]
        if noisy:
            v = min(max(v + sigma[j] * Z[i, j], -x_limit[j]), x_limit[j])
        obs[i, j] = v
    for j in range(ny):
        y[i, j] = obs[i, out_idx[j]]
    obs[i, nx:] = ref[i, k * ny : k * ny + obs.shape[1] - nx]


def observe_rows(rows, X, Z, sigma, noisy, x_limit, ref, K, out_idx, obs, y):
    """``observe_row`` for every env of the bool mask ``rows``."""
    for i in range(X.shape[0]):
        if rows[i]:
            observe_row(i, X, Z, sigma, noisy, x_limit, ref, K[i], out_idx, obs, y)


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)

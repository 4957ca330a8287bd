"""The envs' one compiled step: one control period of every env, ideal or with ``realism`` effects
(``nmpc_gym.realism``), for the single env (a batch of one) and the batched env alike, so the two agree bit for bit
by construction. The ideal env is the rig with no effect: on the env's own sub-step grid (a latency's command
applies at its exact instant, the sub-step it falls in split there), its episodes those of the ideal arithmetic.
A plant of truth that is not compiled (the arm's Pinocchio model) integrates the same pieces (``truth_pieces``).

Templates compiled per plant by ``nmpc_gym.dynamics.integrators.specialise`` (``kernels_for(plant)``). Per env i:

- ``R[i]``: the rig (``realism.to_row``: scalars, then one slot per joint of every per-joint field);
- ``X[i]``: the plant's true state; ``W[i]``: the rig's own state (``W_*`` offsets: the actuator's applied torque,
  the held and the previous command, the motor angle and speed of a flexible joint, the last measured positions and
  velocity estimate, the physical time);
- ``Qt[i], Qc[i], Qn[i]``: the commands waiting for their due time (sorted; an overtaken command is dropped): due
  time [s], whole grid step and fraction, and the command;
- ``Dr[i], Dh[i]``: the ring of the last measurements (the sensor delay); ``M[i]``: the measurement the agent sees.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np
from numba import njit

from nmpc_gym import realism as rl
from nmpc_gym import streams
from nmpc_gym.dynamics import PlantDefinition
from nmpc_gym.dynamics.integrators import deriv, rk4_inplace, specialise
from nmpc_gym.realism import (
    dead_zone,
    low_pass_factor,
    period,
    quantise,
    rate_limited,
    solve_small,
    stribeck,
    torque_speed,
    transmission,
)

KERNELS = (
    "saturate_row",
    "settle_row",
    "row_cost",
    "observe_row",
    "observe_rows",
    "grid_split",
    "due_at",
    "next_piece",
    "enqueue",
    "rig_deriv",
    "actuator",
    "torque_held",
    "lag_half",
    "rig_rk4",
    "rig_step",
    "rig_sense",
    "rig_start",
    "truth_pieces",
)
INLINED = (
    "saturate_row",
    "settle_row",
    "row_cost",
    "observe_row",
    "grid_split",
    "due_at",
    "next_piece",
    "enqueue",
    "rig_deriv",
    "actuator",
    "torque_held",
    "lag_half",
    "rig_rk4",
    "rig_sense",
)  # into rig_step: measured faster than a call per RK4 stage

_S = {n: k for k, n in enumerate(rl.SCALARS)}
GAIN, LAG, RATE, RES, DZ, NLS = (_S[n] for n in rl.ACTUATOR)
RATIO, VS, EPS = _S["static_ratio"], _S["stribeck_velocity"], _S["friction_smoothing"]
COUNTS, SIDE, VMODE, CUTOFF, SDELAY = (
    _S["encoder_counts"],
    _S["encoder_side"],
    _S["velocity"],
    _S["velocity_cutoff"],
    _S["sensor_delay"],
)
LAT, JIT, OVR, HMAX = _S["latency"], _S["jitter"], _S["overrun_probability"], _S["max_substep"]
NS = len(rl.SCALARS)
_J = {n: k for k, n in enumerate(rl.PER_JOINT)}
FC, BV, ARM, STIFF, DAMP, PLAY = (
    _J[n] for n in ("coulomb", "viscous", "armature", "stiffness", "joint_damping", "backlash")
)
LATENCY_ZERO = 1e-9  # [s]: a latency up to this is none (its command applies at once)
ON_GRID = 1e-9  # relative: a due time within this of a grid step's start is that start (no split)
MAX_FLEX_SUBSTEP = 1e-3  # the physics sub-step bound with a flexible joint [s] ...
FLEX_STEPS_PER_RADIAN = 0.2  # ... and at most 0.2 / sqrt(K / J) (an RK4 step well inside its accuracy)


def w_size(nu: int, ny: int) -> int:
    """Length of a rig state row ``W``."""
    return 5 * nu + 2 * ny + 1


# -- templates (plain Python; compiled per plant by ``specialise``) ------------------------------------------------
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


def rig_deriv(z, at, p, r, u_max, pos, vel, nx, out, xa, ua, xo, B):
    """d/dt of the rig's augmented state z = (x, motor angles, motor speeds) with the actuator's torques ``at``.

    The torque on joint j, ``at[j]`` (gain and disturbance included), is cut by the torque-speed line. A rigid
    joint takes it minus the extra friction at the joint speed, and with an armature J the link equations become
    (M + J) ddq = tau - h, solved as (I + B J) ddq = M^-1 (tau - h) with B = M^-1 from unit-torque differences
    of ``deriv`` (exact for input-affine dynamics). A flexible joint's motor (J dw = tau - spring - friction) drives
    the link through the spring-damper with backlash."""
    nu = at.shape[0]
    rigid_armature = False
    for j in range(nu):
        flexible = r[NS + STIFF * nu + j] > 0.0
        speed = z[nx + nu + j] if flexible else z[vel[j]]
        tau = torque_speed(at[j], speed, u_max[j], r[NLS])
        fr = stribeck(speed, r[NS + FC * nu + j], r[RATIO], r[VS], r[EPS], r[NS + BV * nu + j])
        if flexible:
            link = transmission(
                z[nx + j] - z[pos[j]], speed - z[vel[j]], r[NS + STIFF * nu + j], r[NS + DAMP * nu + j],
                r[NS + PLAY * nu + j],
            )  # fmt: skip
            out[nx + j] = z[nx + nu + j]
            out[nx + nu + j] = (tau - link - fr) / r[NS + ARM * nu + j]
            ua[j] = link
        else:
            out[nx + j] = 0.0
            out[nx + nu + j] = 0.0
            ua[j] = tau - fr
            if r[NS + ARM * nu + j] > 0.0:
                rigid_armature = True
    for k in range(nx):
        xa[k] = z[k]
    deriv(xa, ua, p, xo)
    if rigid_armature:
        for j in range(nu):  # B[:, j] = d ddq / d tau_j (out[:nx] as scratch)
            v = ua[j]
            ua[j] = v + 1.0
            deriv(xa, ua, p, out)
            ua[j] = v
            for m in range(nu):
                B[m, j] = out[vel[m]] - xo[vel[m]]
        for m in range(nu):  # (I + B J) ddq = a0, in place on B (as A) and the scratch row of ua
            ua[m] = xo[vel[m]]
            for j in range(nu):
                rigid = r[NS + STIFF * nu + j] == 0.0
                B[m, j] = (1.0 if m == j else 0.0) + (B[m, j] * r[NS + ARM * nu + j] if rigid else 0.0)
        solve_small(B, ua)
        for m in range(nu):
            xo[vel[m]] = ua[m]
    for k in range(nx):
        out[k] = xo[k]


def actuator(c, a0, dist, r, decay, at):
    """The actuator's torques ``at`` at a point of a segment that began at torques a0 with the command c held:
    gain (c + (a0 - c) decay) + dist, decay = exp(-(time into the segment) / lag), the first-order lag solved
    exactly (no lag: gain c + dist)."""
    lagged = r[LAG] > 0.0
    for j in range(c.shape[0]):
        a = c[j] + (a0[j] - c[j]) * decay if lagged else c[j]
        at[j] = r[GAIN] * a + dist[j]


def torque_held(r, nu):
    """Whether rig row r's torque is constant over a piece of the period (no actuator lag, torque-speed line,
    friction, armature or flexible joint): then the plant's state alone is integrated with it."""
    if r[LAG] > 0.0 or r[NLS] > 0.0:
        return False
    for j in range(nu):
        if r[NS + FC * nu + j] != 0.0 or r[NS + BV * nu + j] != 0.0 or r[NS + ARM * nu + j] != 0.0:
            return False
        if r[NS + STIFF * nu + j] != 0.0:
            return False
    return True


def lag_half(h, r):
    """The actuator lag's decay over half an RK4 step of size h, exp(-h / (2 lag)) (0 without a lag)."""
    return np.exp(-0.5 * h / r[LAG]) if r[LAG] > 0.0 else 0.0


def rig_rk4(z, c, a0, dist, p, r, u_max, pos, vel, nx, h, half, k1, k2, k3, k4, tmp, at, xa, ua, xo, B):
    """One classical RK4 step of size h of the augmented state z, in place (the ideal env's RK4 arithmetic), with
    the command c held, from actuator torques a0; returns the lag's decay over the step (the lag solved exactly at
    each stage time from ``half`` = ``lag_half(h, r)``)."""
    m = z.shape[0]
    actuator(c, a0, dist, r, 1.0, at)
    rig_deriv(z, at, p, r, u_max, pos, vel, nx, k1, xa, ua, xo, B)
    for i in range(m):
        tmp[i] = z[i] + 0.5 * h * k1[i]
    actuator(c, a0, dist, r, half, at)
    rig_deriv(tmp, at, p, r, u_max, pos, vel, nx, k2, xa, ua, xo, B)
    for i in range(m):
        tmp[i] = z[i] + 0.5 * h * k2[i]
    rig_deriv(tmp, at, p, r, u_max, pos, vel, nx, k3, xa, ua, xo, B)
    for i in range(m):
        tmp[i] = z[i] + h * k3[i]
    decay = half * half
    actuator(c, a0, dist, r, decay, at)
    rig_deriv(tmp, at, p, r, u_max, pos, vel, nx, k4, xa, ua, xo, B)
    for i in range(m):
        z[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return decay


def grid_split(pos, scale):
    """A position on the integration grid [steps] as (whole steps, fraction in [0, 1)); one within ``ON_GRID`` x
    ``scale`` of a whole number is that number with fraction 0.0 exactly (no split: the steps' own arithmetic)."""
    whole = np.floor(pos + 0.5)
    if abs(pos - whole) <= ON_GRID * scale:
        return whole, 0.0
    d = np.floor(pos)
    return d, pos - d


def due_at(Qt, i, q, base, t0, hT, exact):
    """(grid step, fraction) of queued command q of env i in the current period (grid steps of hT from its start):
    on the exact grid from its whole-step index (``base``: the period's first step), else from its due time [s]
    (``t0``: the period's start)."""
    if exact:
        return Qt[i, q, 1] - base, Qt[i, q, 2]
    pos = (Qt[i, q, 0] - t0) / hT
    return grid_split(pos, max(1.0, abs(pos)))


def next_piece(Qt, Qc, Qn, i, base, t0, hT, exact, hold, sub, t):
    """The next piece of the period: the commands due by grid position (sub, t) applied (``hold`` := the latest,
    the queue shifted), then (length [s], the next position): to the next command's due time inside grid step
    sub, else to the step's end (a whole step is hT itself)."""
    n = Qn[i]
    head = 0
    while head < n:
        g, f = due_at(Qt, i, head, base, t0, hT, exact)
        if g > sub or (g == sub and f > t):
            break
        for j in range(hold.shape[0]):
            hold[j] = Qc[i, head, j]
        head += 1
    if head > 0:
        for m in range(head, n):
            for c in range(3):
                Qt[i, m - head, c] = Qt[i, m, c]
            for j in range(hold.shape[0]):
                Qc[i, m - head, j] = Qc[i, m, j]
        n -= head
        Qn[i] = n
    switch = 1.0
    if n > 0:
        g, f = due_at(Qt, i, 0, base, t0, hT, exact)
        if g == sub:
            switch = f
    if switch == 1.0:
        return (hT if t == 0.0 else (1.0 - t) * hT), sub + 1, 0.0
    return (switch - t) * hT, sub, switch


def enqueue(Qt, Qc, Qn, i, c, base, t0, latency, h, exact):
    """Command c of env i joins the queue, due ``latency`` [s] after the period's start (``t0`` on the plant's
    clock, grid step ``base``), after dropping the queued commands it overtakes (due no earlier than it)."""
    g, f = grid_split(latency / h, latency / h) if latency > LATENCY_ZERO else (0.0, 0.0)
    g += base
    due = t0 + latency
    n = Qn[i]
    while n > 0 and (
        (Qt[i, n - 1, 1] > g or (Qt[i, n - 1, 1] == g and Qt[i, n - 1, 2] >= f)) if exact else Qt[i, n - 1, 0] >= due
    ):
        n -= 1
    Qt[i, n, 0], Qt[i, n, 1], Qt[i, n, 2] = due, g, f
    for j in range(c.shape[0]):
        Qc[i, n, j] = c[j]
    Qn[i] = n + 1


def rig_step(
    X, U, P, R, W, Qt, Qc, Qn, Dr, Dh, M, dt, h_env, env_latency, K, n_steps, ref, out_idx, vel, Q, Rw, x_limit,
    u_max, dist, k_dist, active, Jz, Ou, Os, Zn, sigma, noisy, obs, y, cost, sat, div, trunc,
):  # fmt: skip
    """One control period of every active env with its rig ``R[i]`` (the module docstring names the arrays).

    The saturated action becomes the command (rate limit, DAC resolution, dead zone) and joins the queue, due
    ``env_latency + latency`` later; the period T (``realism.period`` from the draws ``Jz``, ``Ou``, ``Os``) is
    integrated on a grid of RK4 steps, each grid step that a command's due time falls in split there exactly
    (``next_piece``). The grid: the env's sub-steps h_env when the period is dt and the sub-step bound allows
    them (due positions from whole steps and fractions: the ideal env's arithmetic), else nT steps of T / nT no
    longer than the bound (h_env, ``max_substep``, 1 ms or less with a flexible joint; due positions from the
    plant's clock, within 1e-9 of a step's start is that start). Then: divergence (clipped into bounds), stage
    cost of the saturated action against the reference
    at the new period, truncation, and the measurement (``rig_sense``, noise ``sigma Zn[i]``) and observation."""
    N, nx = X.shape
    nu = U.shape[1]
    ny = out_idx.shape[0]
    nsub = int(round(dt / h_env))
    mz = nx + 2 * nu
    z = np.empty(mz)
    k1, k2, k3, k4, tmp = np.empty(mz), np.empty(mz), np.empty(mz), np.empty(mz), np.empty(mz)
    xa, xo, ua, B = np.empty(nx), np.empty(nx), np.empty(nu), np.empty((nu, nu))
    u, c, hold, d, a0, at = np.empty(nu), np.empty(nu), np.empty(nu), np.empty(nu), np.empty(nu), np.empty(nu)
    r, p, meas = np.empty(R.shape[1]), np.empty(P.shape[1]), np.empty(nx)  # rows copied, not viewed (cheaper)
    xs = np.empty(nx)
    for i in range(N):
        if not active[i]:
            continue
        for q in range(r.shape[0]):
            r[q] = R[i, q]
        for q in range(p.shape[0]):
            p[q] = P[i, q]
        s = saturate_row(U, i, u_max, u)
        for j in range(nu):
            cj = rate_limited(u[j], W[i, 2 * nu + j], r[RATE] * u_max[j] * dt)
            W[i, 2 * nu + j] = cj
            c[j] = dead_zone(quantise(cj, r[RES] * u_max[j]), r[DZ] * u_max[j])
        k = K[i]
        for j in range(nu):
            d[j] = dist[i, j] if k >= k_dist else 0.0
        t0 = W[i, 5 * nu + 2 * ny]
        T = period(dt, r[JIT], Jz[i], Ou[i] < r[OVR], Os[i])
        hmax = h_env if r[HMAX] <= 0.0 else min(h_env, r[HMAX])
        for j in range(nu):
            kj = r[NS + STIFF * nu + j]
            if kj > 0.0:
                hmax = min(hmax, MAX_FLEX_SUBSTEP, FLEX_STEPS_PER_RADIAN / np.sqrt(kj / r[NS + ARM * nu + j]))
        # the exact grid (the env's sub-steps, a latency's split where the ideal env splits it) unless the period
        # or the sub-step differs from the env's; then steps of T / nT <= hmax, due times from the plant's clock
        exact = r[JIT] == 0.0 and r[OVR] == 0.0 and hmax >= h_env
        nT = nsub if exact else max(1, int(np.ceil(T / hmax - 1e-9)))
        hT = h_env if exact else T / nT
        base = float(k * nsub)
        if env_latency + r[LAT] > LATENCY_ZERO or not torque_held(r, nu):
            enqueue(Qt, Qc, Qn, i, c, base, t0, env_latency + r[LAT], h_env, exact)
        for q in range(nx):
            z[q] = X[i, q]
        for j in range(nu):
            a0[j] = W[i, j]
            z[nx + j] = W[i, 3 * nu + j]
            z[nx + nu + j] = W[i, 4 * nu + j]
            hold[j] = W[i, nu + j]
        half_step = lag_half(hT, r)
        sub, t = 0, 0.0
        if torque_held(r, nu):  # the plant's own RK4 on x with the piece's torque (the same arithmetic, cheaper)
            for q in range(nx):
                xs[q] = z[q]
            if env_latency + r[LAT] <= LATENCY_ZERO:  # the command applies at once (and overtakes any queued)
                Qn[i] = 0
                for j in range(nu):
                    hold[j] = c[j]
                    ua[j] = r[GAIN] * c[j] + d[j]
                rk4_inplace(xs, ua, p, hT, nT, k1, k2, k3, k4, tmp)
                sub = nT
            while sub < nT:
                length, sub, t = next_piece(Qt, Qc, Qn, i, base, t0, hT, exact, hold, sub, t)
                for j in range(nu):
                    ua[j] = r[GAIN] * hold[j] + d[j]
                rk4_inplace(xs, ua, p, length, 1, k1, k2, k3, k4, tmp)
            for q in range(nx):
                z[q] = xs[q]
        while sub < nT:
            length, sub, t = next_piece(Qt, Qc, Qn, i, base, t0, hT, exact, hold, sub, t)
            half = half_step if length == hT else lag_half(length, r)
            decay = rig_rk4(z, hold, a0, d, p, r, u_max, out_idx, vel, nx, length, half, k1, k2, k3, k4, tmp, at, xa,
                            ua, xo, B)  # fmt: skip
            for j in range(nu):  # the lag's state at the piece's end
                a0[j] = hold[j] + (a0[j] - hold[j]) * decay
        W[i, 5 * nu + 2 * ny] = t0 + T
        for j in range(nu):
            W[i, j] = a0[j]
            W[i, nu + j] = hold[j]
            W[i, 3 * nu + j] = z[nx + j]
            W[i, 4 * nu + j] = z[nx + nu + j]
        k += 1
        K[i] = k
        bad = settle_row(z, x_limit)  # the plant's state: z's first nx entries
        for q in range(nx):
            X[i, q] = z[q]
        cst = row_cost(z, u, ref, i, k, out_idx, Q, Rw)
        cost[i] = cst
        sat[i] = s
        div[i] = bad
        trunc[i] = k >= n_steps
        if r[COUNTS] == 0.0 and r[VMODE] == 0.0 and r[SDELAY] == 0.0:  # the state itself, with the noise
            for q in range(nx):
                v = X[i, q]
                if noisy:
                    v = min(max(v + sigma[q] * Zn[i, q], -x_limit[q]), x_limit[q])
                M[i, q] = v
        else:
            rig_sense(i, X, W, r, Dr, Dh, M, Zn, sigma, noisy, x_limit, out_idx, vel, dt, False, meas)
        for q in range(nx):
            obs[i, q] = M[i, q]
        for j in range(ny):
            y[i, j] = M[i, out_idx[j]]
        obs[i, nx:] = ref[i, k * ny : k * ny + obs.shape[1] - nx]


def rig_sense(i, X, W, r, Dr, Dh, M, Zn, sigma, noisy, x_limit, out_idx, vel, dt, first, m):
    """Env i's measurement into ``M[i]``: its state with noise ``sigma Zn[i]`` (clipped to the limits), the positions
    read by the encoder (link or motor side, quantised), the velocities estimated from them (backward difference
    over dt, low-passed) when asked, all through the ring of ``sensor_delay`` samples. ``first``: the episode's
    first measurement (the ring filled with it, the difference velocity 0). ``r``: env i's rig row; ``m``: scratch
    of the state's size."""
    nx = X.shape[1]
    ny = out_idx.shape[0]
    nu = (W.shape[1] - 2 * ny - 1) // 5
    for q in range(nx):
        v = X[i, q]
        if noisy:
            v = min(max(v + sigma[q] * Zn[i, q], -x_limit[q]), x_limit[q])
        m[q] = v
    quantum = 2.0 * np.pi / r[COUNTS] if r[COUNTS] > 0.0 else 0.0
    alpha = low_pass_factor(r[CUTOFF], dt)
    for j in range(ny):
        pj = m[out_idx[j]]
        if r[SIDE] == 1.0 and r[NS + STIFF * nu + j] > 0.0:
            pj = W[i, 3 * nu + j] + (m[out_idx[j]] - X[i, out_idx[j]])  # the motor angle (with the same noise)
        pj = quantise(pj, quantum)
        m[out_idx[j]] = pj
        if r[VMODE] == 1.0:
            v = 0.0 if first else (pj - W[i, 5 * nu + j]) / dt
            v = alpha * W[i, 5 * nu + ny + j] + (1.0 - alpha) * v if not first else 0.0
            W[i, 5 * nu + ny + j] = v
            m[vel[j]] = v
        W[i, 5 * nu + j] = pj
    depth = int(r[SDELAY]) + 1
    if first:
        for s in range(depth):
            for q in range(nx):
                Dr[i, s, q] = m[q]
        Dh[i] = 0
    else:
        Dh[i] = (Dh[i] + 1) % depth
        for q in range(nx):
            Dr[i, Dh[i], q] = m[q]
    oldest = (Dh[i] + 1) % depth
    for q in range(nx):
        M[i, q] = Dr[i, oldest, q]


def rig_start(rows, X, W, R, Qn, Dr, Dh, M, Zn, sigma, noisy, x_limit, out_idx, vel, dt):
    """A new episode's rig state for the envs ``rows`` (indices): the actuator at rest, no command yet (zero
    torque until the first is due), a flexible joint's motor at the link, time 0, the first measurement."""
    nu = (W.shape[1] - 2 * out_idx.shape[0] - 1) // 5
    for k in range(rows.shape[0]):
        i = rows[k]
        for q in range(W.shape[1]):
            W[i, q] = 0.0
        for j in range(nu):
            W[i, 3 * nu + j] = X[i, out_idx[j]]
            W[i, 4 * nu + j] = X[i, vel[j]]
        Qn[i] = 0
        rig_sense(i, X, W, R[i], Dr, Dh, M, Zn, sigma, noisy, x_limit, out_idx, vel, dt, True, np.empty(X.shape[1]))


def truth_pieces(Qt, Qc, Qn, c, k, nsub, h, latency, hold, lengths, commands):
    """Period k of an ideal env whose plant of truth steps outside the kernels (the arm's Pinocchio model): command
    c joins the queue of row 0 (due ``latency`` [s] later), and the period's pieces on the sub-step grid (size h)
    are written as ``lengths[m]`` [s] with the command held ``commands[m]`` (``hold``: the command held when the
    period starts, updated); returns their number. The same queue and split as ``rig_step``."""
    base = float(k * nsub)
    enqueue(Qt, Qc, Qn, 0, c, base, 0.0, latency, h, True)
    sub, t, m = 0, 0.0, 0
    while sub < nsub:
        length, sub, t = next_piece(Qt, Qc, Qn, 0, base, 0.0, h, True, hold, sub, t)
        lengths[m] = length
        for j in range(hold.shape[0]):
            commands[m, j] = hold[j]
        m += 1
    return m


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


@njit(cache=True)
def draw_rows(S, active, R, Jz, Ou, Os, noisy, Zn):
    """The per-step draws of the envs of the bool mask ``active`` from their generator rows, in the single env's
    order: the period's jitter (a standard normal, if the rig has jitter), the overrun (two uniforms, if it has
    overruns), then the measurement noise."""
    for i in range(active.shape[0]):
        if active[i]:
            if R[i, JIT] > 0.0:
                Jz[i] = streams.standard_normal(S, i)
            if R[i, OVR] > 0.0:
                Ou[i] = streams.random(S, i)
                Os[i] = stretch_of(streams.random(S, i))
            if noisy:
                for j in range(Zn.shape[1]):
                    Zn[i, j] = streams.standard_normal(S, i)


@njit(cache=True)
def stretch_of(u01):
    """An overrun's stretch [periods] from a U(0, 1) number: U(OVERRUN)."""
    return rl.OVERRUN[0] + u01 * (rl.OVERRUN[1] - rl.OVERRUN[0])


class RigRows:
    """The rig arrays of ``n`` envs of one task, and its compiled step: the single env holds one row, the batch
    one per env (the same kernels, so the two agree bit for bit).

    Args:
        n: number of envs.
        env: the single env whose task and ``realism`` plan (``TrackingEnv.rig_plan``) the rows run.
    """

    def __init__(self, n: int, env: Any) -> None:
        task, plan = env.task, env.kernel_plan
        nx, nu, ny = task.nx, task.nu, task.ny
        self.nu, self.dt = nu, env.dt
        self.base, self.slots, self.low, self.high, self.kinds = plan
        self.R = np.tile(self.base, (n, 1))
        self.W = np.zeros((n, w_size(nu, ny)))
        self._highest = self.base.copy()  # each slot's largest value in the family (sizes the queue and ring)
        self._highest[self.slots] = np.maximum(self._highest[self.slots], self.high)
        self.Qt, self.Qc, self.Qn = np.zeros((n, 0, 3)), np.zeros((n, 0, nu)), np.zeros(n, dtype=np.int64)
        self.ensure_latency(env.latency)
        depth = int(self._highest[SDELAY]) + 1
        self.Dr, self.Dh, self.M = np.zeros((n, depth, nx)), np.zeros(n, dtype=np.int64), np.zeros((n, nx))
        self.Jz, self.Ou, self.Os = np.zeros(n), np.ones(n), np.zeros(n)
        self.vel = np.array(env.plant.velocity_index, dtype=np.int64)
        self.kernels = kernels_for(env.plant)

    def ensure_latency(self, env_latency: float) -> None:
        """Room in the command queue for every command still waiting at a total latency of ``env_latency`` plus
        the rig's largest (the queue keeps what it holds)."""
        shortest = self.dt - 3.0 * self._highest[JIT]  # the shortest period the jitter allows (> 0)
        cap = int(np.ceil((env_latency + self._highest[LAT]) / shortest)) + 2
        n = self.Qt.shape[0]
        if cap > self.Qt.shape[1]:
            Qt, Qc = np.zeros((n, cap, 3)), np.zeros((n, cap, self.nu))
            Qt[:, : self.Qt.shape[1]], Qc[:, : self.Qc.shape[1]] = self.Qt, self.Qc
            self.Qt, self.Qc = Qt, Qc

    def draw(self, i: int, rng: np.random.Generator) -> None:
        """Row i's rig for a new episode from ``rng`` (the base, with each ranged slot drawn in order)."""
        self.R[i] = self.base
        for s, lo, hi, kind in zip(self.slots, self.low, self.high, self.kinds, strict=True):
            self.R[i, s] = rl.draw_value(rng.random(), lo, hi, kind)

    def draw_step(self, i: int, rng: np.random.Generator) -> None:
        """Row i's per-step draws from ``rng`` (``draw_rows``' order, without the noise)."""
        if self.R[i, JIT] > 0.0:
            self.Jz[i] = rng.standard_normal()
        if self.R[i, OVR] > 0.0:
            self.Ou[i] = rng.random()
            self.Os[i] = stretch_of(rng.random())

    def realism(self, i: int) -> rl.Realism:
        """Row i's rig as a ``Realism`` (what ``info["realism"]`` reports)."""
        return rl.from_row(self.R[i], self.nu)

"""The envs' one compiled step: one control period of every env, ideal or with ``realism`` effects
(``nmpc_gym.realism``), for the single env (a batch of one) and the batched env alike, so the two agree bit for bit
by construction. The ideal env is the rig with no effect: on the env's own sub-step grid (a latency's command
applies at its exact instant, the sub-step it falls in split there), its episodes those of the ideal arithmetic.
A plant of truth that is not compiled (the arm's Pinocchio model) integrates the same pieces (``truth_pieces``).

Templates compiled per plant by ``nmpc_gym.dynamics.integrators.specialise`` (``kernels_for(plant)``); the
arrays, per env i (``StepRows`` holds them and is the kernels' typed facade):

- ``X[i]``: the plant's true state; ``R[i]``: the rig (``realism.to_row``: scalars, then one slot per joint of every
  per-joint field; the ideal row has no effect);
- ``W[i]``: the step's own state (the actuator's applied torque, the held and the previous command, the motor angle
  and speed of a flexible joint, the last measured positions and velocity estimate, the plant's clock); ``M[i]``:
  the measurement the agent sees;
- ``Q[i]``: the commands waiting for their due time (sorted; an overtaken command is dropped): due time [s], whole
  grid step and fraction, and the command; ``I[i]``: the period, the queue's length, the sensor ring's head and
  whether the env steps; ``Dr[i]``: the ring of the last measurements (the sensor delay);
- ``Z[i]``: the per-step draws (the measurement noise, then the jitter, overrun and stretch draws);
- ``C``, ``CI``: the task's constants (``C_FIXED`` and ``CI_FIXED`` scalars, then the vectors ``task_views`` names).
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
    "saturate_row", "settle_row", "row_cost", "observe_row", "observe_rows", "task_views", "armature_accelerations",
    "augmented_deriv", "actuator", "torque_held", "lag_half", "augmented_rk4", "grid_split", "due_at", "next_piece",
    "enqueue", "command", "period_grid", "apply_at_once", "rigid_deriv", "rigid_rk4", "rigid", "integrate",
    "period_step", "sense_row", "episode_start", "truth_pieces",
)  # fmt: skip
# inlined into their callers: measured faster than a call per RK4 stage (the plant's deriv stays a call); the two
# RK4 steps stay calls (one per step: inlining them too measured 3 % faster but compiles 1.5x longer on a cold cache)
CALLED = ("observe_rows", "period_step", "episode_start", "truth_pieces", "augmented_rk4", "rigid_rk4")
INLINED = tuple(n for n in KERNELS if n not in CALLED)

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
C_FIXED = 3  # the constants row C: dt, the sub-step, the env's latency, then the task's vectors
CI_FIXED = 4  # the integer row CI: episode length, first disturbed period, noisy, sub-steps, then indices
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


def observe_row(i, M, ref, k, ny, obs):
    """Env i's observation at period k into ``obs[i]``: its measurement ``M[i]``, then the reference preview."""
    nx = M.shape[1]
    for j in range(nx):
        obs[i, j] = M[i, j]
    obs[i, nx:] = ref[i, k * ny : k * ny + obs.shape[1] - nx]


def observe_rows(rows, M, ref, I, ny, obs):
    """``observe_row`` for every env of the bool mask ``rows`` (at its period ``I[i, 0]``)."""
    for i in range(M.shape[0]):
        if rows[i]:
            observe_row(i, M, ref, I[i, 0], ny, obs)


def task_views(C, CI, nx, nu):
    """The task's constants as views: (output weights, input weights, state limits, input limits, noise std,
    output indices, velocity indices) of the rows ``C`` and ``CI`` (``StepRows`` lays them out)."""
    ny = (CI.shape[0] - CI_FIXED) // 2
    o = C_FIXED
    Q, Rw = C[o : o + ny], C[o + ny : o + ny + nu]
    o += ny + nu
    x_limit, u_max, sigma = C[o : o + nx], C[o + nx : o + nx + nu], C[o + nx + nu : o + 2 * nx + nu]
    return Q, Rw, x_limit, u_max, sigma, CI[CI_FIXED : CI_FIXED + ny], CI[CI_FIXED + ny : CI_FIXED + 2 * ny]


def armature_accelerations(x, ua, p, r, vel, f, scratch, B):
    """The joint accelerations in f (``deriv`` at x with the torques ua) corrected for the rigid joints' armature J:
    (M + J) ddq = tau - h, solved as (I + B J) ddq = M^-1 (tau - h) with B = M^-1 from unit-torque differences of
    ``deriv`` (exact for input-affine dynamics; a flexible joint's motor carries its own inertia). ``ua`` is
    overwritten; ``scratch``: a state-sized row."""
    nu = ua.shape[0]
    for j in range(nu):  # B[:, j] = d ddq / d tau_j
        v = ua[j]
        ua[j] = v + 1.0
        deriv(x, ua, p, scratch)
        ua[j] = v
        for m in range(nu):
            B[m, j] = scratch[vel[m]] - f[vel[m]]
    for m in range(nu):  # (I + B J) ddq = a0, in place on B (as A) and ua
        ua[m] = f[vel[m]]
        for j in range(nu):
            rigid = r[NS + STIFF * nu + j] == 0.0
            B[m, j] = (1.0 if m == j else 0.0) + (B[m, j] * r[NS + ARM * nu + j] if rigid else 0.0)
    solve_small(B, ua)
    for m in range(nu):
        f[vel[m]] = ua[m]


def augmented_deriv(z, at, p, r, u_max, pos, vel, nx, out, xa, ua, xo, B):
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
        armature_accelerations(xa, ua, p, r, vel, xo, out, B)  # out as scratch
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


def augmented_rk4(z, p, r, h, half, u_max, pos, vel, S, Sx, Su, B):
    """One classical RK4 step of size h of the augmented state z, in place (the ideal env's RK4 arithmetic), with
    the command ``Su[2]`` held, from actuator torques ``Su[4]`` (disturbance ``Su[3]``); returns the lag's decay
    over the step (the lag solved exactly at each stage time from ``half`` = ``lag_half(h, r)``). Scratch: the
    stages and a state (``S``: k1, k2, k3, k4, tmp), ``Sx`` (two plant states), ``Su`` (inputs)."""
    m = z.shape[0]
    nx = Sx.shape[1]
    c, d, a0, at, ua = Su[2], Su[3], Su[4], Su[5], Su[6]
    k1, k2, k3, k4, tmp = S[0], S[1], S[2], S[3], S[4]
    actuator(c, a0, d, r, 1.0, at)
    augmented_deriv(z, at, p, r, u_max, pos, vel, nx, k1, Sx[0], ua, Sx[1], B)
    for i in range(m):
        tmp[i] = z[i] + 0.5 * h * k1[i]
    actuator(c, a0, d, r, half, at)
    augmented_deriv(tmp, at, p, r, u_max, pos, vel, nx, k2, Sx[0], ua, Sx[1], B)
    for i in range(m):
        tmp[i] = z[i] + 0.5 * h * k2[i]
    augmented_deriv(tmp, at, p, r, u_max, pos, vel, nx, k3, Sx[0], ua, Sx[1], B)
    for i in range(m):
        tmp[i] = z[i] + h * k3[i]
    decay = half * half
    actuator(c, a0, d, r, decay, at)
    augmented_deriv(tmp, at, p, r, u_max, pos, vel, nx, k4, Sx[0], ua, Sx[1], B)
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


def due_at(Q, i, q, base, t0, hT, exact):
    """(grid step, fraction) of queued command q of env i in the current period (grid steps of hT from its start):
    on the exact grid from its whole-step index (``base``: the period's first step), else from its due time [s]
    (``t0``: the period's start)."""
    if exact:
        return Q[i, q, 1] - base, Q[i, q, 2]
    pos = (Q[i, q, 0] - t0) / hT
    return grid_split(pos, max(1.0, abs(pos)))


def next_piece(Q, I, i, grid, hold, sub, t):
    """The next piece of the period on ``grid`` = (first grid step, start time [s], step hT, steps, exact, latency):
    the commands due by grid position (sub, t) applied (``hold`` := the latest, the queue shifted), then (length
    [s], the next position): to the next command's due time inside grid step sub, else to the step's end (a whole
    step is hT itself)."""
    base, t0, hT, exact = grid[0], grid[1], grid[2], grid[4]
    n = I[i, 1]
    head = 0
    while head < n:
        g, f = due_at(Q, i, head, base, t0, hT, exact)
        if g > sub or (g == sub and f > t):
            break
        for j in range(hold.shape[0]):
            hold[j] = Q[i, head, 3 + j]
        head += 1
    if head > 0:
        for m in range(head, n):
            for c in range(Q.shape[2]):
                Q[i, m - head, c] = Q[i, m, c]
        n -= head
        I[i, 1] = n
    switch = 1.0
    if n > 0:
        g, f = due_at(Q, i, 0, base, t0, hT, exact)
        if g == sub:
            switch = f
    if switch == 1.0:
        return (hT if t == 0.0 else (1.0 - t) * hT), sub + 1, 0.0
    return (switch - t) * hT, sub, switch


def enqueue(Q, I, i, c, grid, h):
    """Command c of env i joins the queue, due the grid's latency [s] after the period's start (grid step ``base``,
    time ``t0`` on the plant's clock), after dropping the queued commands it overtakes (due no earlier than it)."""
    base, t0, exact, latency = grid[0], grid[1], grid[4], grid[5]
    g, f = grid_split(latency / h, latency / h) if latency > LATENCY_ZERO else (0.0, 0.0)
    g += base
    due = t0 + latency
    n = I[i, 1]
    while n > 0 and (
        (Q[i, n - 1, 1] > g or (Q[i, n - 1, 1] == g and Q[i, n - 1, 2] >= f)) if exact else Q[i, n - 1, 0] >= due
    ):
        n -= 1
    Q[i, n, 0], Q[i, n, 1], Q[i, n, 2] = due, g, f
    for j in range(c.shape[0]):
        Q[i, n, 3 + j] = c[j]
    I[i, 1] = n + 1


def command(U, i, W, r, u_max, dt, Su):
    """Env i's saturated action into ``Su[0]`` and the command it becomes into ``Su[1]`` (rate limit, DAC
    resolution, dead zone; the rate limiter's state in ``W``); returns whether the action saturated."""
    nu = Su.shape[1]
    s = saturate_row(U, i, u_max, Su[0])
    for j in range(nu):
        cj = rate_limited(Su[0, j], W[i, 2 * nu + j], r[RATE] * u_max[j] * dt)
        W[i, 2 * nu + j] = cj
        Su[1, j] = dead_zone(quantise(cj, r[RES] * u_max[j]), r[DZ] * u_max[j])
    return s


def period_grid(r, T, dt, h_env, nsub, nu):
    """(exact, steps nT, step hT) of a period of length T: the env's own sub-steps (exact: due positions as whole
    steps and fractions, the ideal env's arithmetic) when the period is dt and the sub-step bound allows them, else
    nT steps of T / nT no longer than the bound (h_env, ``max_substep``, 1 ms or less with a flexible joint)."""
    hmax = h_env if r[HMAX] <= 0.0 else min(h_env, r[HMAX])
    for j in range(nu):
        kj = r[NS + STIFF * nu + j]
        if kj > 0.0:
            hmax = min(hmax, MAX_FLEX_SUBSTEP, FLEX_STEPS_PER_RADIAN / np.sqrt(kj / r[NS + ARM * nu + j]))
    if r[JIT] == 0.0 and r[OVR] == 0.0 and hmax >= h_env:
        return True, nsub, h_env
    nT = max(1, int(np.ceil(T / hmax - 1e-9)))
    return False, nT, T / nT


def apply_at_once(z, p, r, I, i, hT, nT, S, Sx, Su):
    """A period whose command ``Su[1]`` applies at once (no latency; it overtakes any queued) with a torque held
    over the period (``torque_held``): the plant's own nT RK4 steps of hT on z's plant state (the pieces'
    arithmetic)."""
    nx, nu = Sx.shape[1], Su.shape[1]
    xs, ua = Sx[2], Su[6]
    I[i, 1] = 0
    for j in range(nu):
        Su[2, j] = Su[1, j]
        ua[j] = r[GAIN] * Su[1, j] + Su[3, j]
    for q in range(nx):
        xs[q] = z[q]
    rk4_inplace(xs, ua, p, hT, nT, S[0], S[1], S[2], S[3], S[4])
    for q in range(nx):
        z[q] = xs[q]


def rigid_deriv(x, at, p, r, u_max, vel, out, ua, scratch, B):
    """``augmented_deriv`` for rigid joints, on the plant's state x alone (no motor states): the torques ``at`` cut
    by the torque-speed line, minus the friction the model lacks, and the armature's (M + J) ddq = tau - h; the same
    arithmetic (``scratch``: a state-sized row for the unit-torque differences)."""
    nu = at.shape[0]
    armature = False
    for j in range(nu):
        speed = x[vel[j]]
        tau = torque_speed(at[j], speed, u_max[j], r[NLS])
        ua[j] = tau - stribeck(speed, r[NS + FC * nu + j], r[RATIO], r[VS], r[EPS], r[NS + BV * nu + j])
        if r[NS + ARM * nu + j] > 0.0:
            armature = True
    deriv(x, ua, p, out)
    if armature:
        armature_accelerations(x, ua, p, r, vel, out, scratch, B)


def rigid_rk4(x, p, r, h, half, u_max, vel, S, Sx, Su, B):
    """``augmented_rk4`` for rigid joints, on the plant's state x alone (``rigid_deriv``): the same arithmetic
    on x, without the motor states' copies."""
    n = x.shape[0]
    c, d, a0, at, ua = Su[2], Su[3], Su[4], Su[5], Su[6]
    k1, k2, k3, k4, tmp, scratch = S[0], S[1], S[2], S[3], S[4], Sx[0]
    actuator(c, a0, d, r, 1.0, at)
    rigid_deriv(x, at, p, r, u_max, vel, k1, ua, scratch, B)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    actuator(c, a0, d, r, half, at)
    rigid_deriv(tmp, at, p, r, u_max, vel, k2, ua, scratch, B)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    rigid_deriv(tmp, at, p, r, u_max, vel, k3, ua, scratch, B)
    for i in range(n):
        tmp[i] = x[i] + h * k3[i]
    decay = half * half
    actuator(c, a0, d, r, decay, at)
    rigid_deriv(tmp, at, p, r, u_max, vel, k4, ua, scratch, B)
    for i in range(n):
        x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return decay


def rigid(r, nu):
    """Whether every joint of rig row r is rigid (no stiffness: no motor-side state)."""
    for j in range(nu):
        if r[NS + STIFF * nu + j] != 0.0:
            return False
    return True


def integrate(z, p, r, Q, I, i, grid, u_max, pos, vel, S, Sx, Su, B):
    """The period on ``grid`` (``next_piece``), in place on the augmented state z: the command ``Su[1]`` queued,
    each piece one RK4 step with the
    command held (``Su[2]``) from the actuator's state (``Su[4]``); a torque held over a piece integrates the
    plant's own RK4 on x (the same arithmetic, cheaper)."""
    nx, nu = Sx.shape[1], Su.shape[1]
    hT, nT = grid[2], grid[3]
    c, hold, d, a0, ua, xs = Su[1], Su[2], Su[3], Su[4], Su[6], Sx[2]
    held = torque_held(r, nu)
    sub, t = 0, 0.0
    enqueue(Q, I, i, c, grid, grid[6])
    if held:
        for q in range(nx):
            xs[q] = z[q]
        while sub < nT:
            length, sub, t = next_piece(Q, I, i, grid, hold, sub, t)
            for j in range(nu):
                ua[j] = r[GAIN] * hold[j] + d[j]
            rk4_inplace(xs, ua, p, length, 1, S[0], S[1], S[2], S[3], S[4])
        for q in range(nx):
            z[q] = xs[q]
        return
    half_step = lag_half(hT, r)
    solid = rigid(r, nu)  # rigid joints: the plant's state alone (the same arithmetic on x, fewer copies)
    if solid:
        for q in range(nx):
            xs[q] = z[q]
    while sub < nT:
        length, sub, t = next_piece(Q, I, i, grid, hold, sub, t)
        half = half_step if length == hT else lag_half(length, r)
        if solid:
            decay = rigid_rk4(xs, p, r, length, half, u_max, vel, S, Sx, Su, B)
        else:
            decay = augmented_rk4(z, p, r, length, half, u_max, pos, vel, S, Sx, Su, B)
        for j in range(nu):  # the lag's state at the piece's end
            a0[j] = hold[j] + (a0[j] - hold[j]) * decay
    if solid:
        for q in range(nx):
            z[q] = xs[q]


def period_step(X, U, P, ref, dist, R, W, M, Q, I, Dr, Z, C, CI, obs, F):
    """One control period of every env i with ``I[i, 3]`` set, with its rig ``R[i]`` (the module docstring names
    the arrays; ``StepRows.step`` calls it).

    The saturated action becomes the command (``command``) and joins the queue, due ``env_latency + latency``
    later; the period T (``realism.period`` from the draws in ``Z``) is integrated on a grid of RK4 steps
    (``period_grid``), each grid step that a command's due time falls in split there exactly (``next_piece``;
    off the exact grid, due positions from the plant's clock, within 1e-9 of a step's start is that start). Then:
    divergence (clipped into bounds), stage cost of the saturated action against the reference at the new period,
    truncation (``F[i]``: cost, saturated, diverged, truncated), the measurement (``sense_row``) and the
    observation."""
    N, nx = X.shape
    nu = U.shape[1]
    Qw, Rw, x_limit, u_max, sigma, out_idx, vel = task_views(C, CI, nx, nu)
    ny = out_idx.shape[0]
    dt, h_env, n_steps, k_dist, noisy, nsub = C[0], C[1], CI[0], CI[1], CI[2] != 0, CI[3]
    mz = nx + 2 * nu
    z, S, Sx, Su, B = np.empty(mz), np.empty((5, mz)), np.empty((3, nx)), np.empty((7, nu)), np.empty((nu, nu))
    r, p, meas = np.empty(R.shape[1]), np.empty(P.shape[1]), np.empty(nx)  # rows copied, not viewed (cheaper)
    for i in range(N):
        if I[i, 3] == 0:
            continue
        for q in range(r.shape[0]):
            r[q] = R[i, q]
        for q in range(p.shape[0]):
            p[q] = P[i, q]
        s = command(U, i, W, r, u_max, dt, Su)
        k = I[i, 0]
        for j in range(nu):
            Su[3, j] = dist[i, j] if k >= k_dist else 0.0
        t0 = W[i, 5 * nu + 2 * ny]
        T = period(dt, r[JIT], Z[i, nx], Z[i, nx + 1] < r[OVR], Z[i, nx + 2])
        exact, nT, hT = period_grid(r, T, dt, h_env, nsub, nu)
        grid = (float(k * nsub), t0, hT, nT, exact, C[2] + r[LAT], h_env)
        for q in range(nx):
            z[q] = X[i, q]
        for j in range(nu):
            Su[4, j] = W[i, j]
            z[nx + j] = W[i, 3 * nu + j]
            z[nx + nu + j] = W[i, 4 * nu + j]
            Su[2, j] = W[i, nu + j]
        if grid[5] <= LATENCY_ZERO and torque_held(r, nu):  # applied at once: the plant's own RK4 (inline: faster)
            apply_at_once(z, p, r, I, i, hT, nT, S, Sx, Su)
        else:
            integrate(z, p, r, Q, I, i, grid, u_max, out_idx, vel, S, Sx, Su, B)
        W[i, 5 * nu + 2 * ny] = t0 + T
        for j in range(nu):
            W[i, j] = Su[4, j]
            W[i, nu + j] = Su[2, j]
            W[i, 3 * nu + j] = z[nx + j]
            W[i, 4 * nu + j] = z[nx + nu + j]
        k += 1
        I[i, 0] = k
        bad = settle_row(z, x_limit)  # the plant's state: z's first nx entries
        for q in range(nx):
            X[i, q] = z[q]
        F[i, 0] = row_cost(z, Su[0], ref, i, k, out_idx, Qw, Rw)
        F[i, 1], F[i, 2], F[i, 3] = s, bad, k >= n_steps
        if r[COUNTS] == 0.0 and r[VMODE] == 0.0 and r[SDELAY] == 0.0:  # the state itself, with the noise
            for q in range(nx):
                v = X[i, q]
                if noisy:
                    v = min(max(v + sigma[q] * Z[i, q], -x_limit[q]), x_limit[q])
                M[i, q] = v
        else:
            sense_row(i, X, W, M, r, Dr, I, Z, C, CI, False, meas)
        observe_row(i, M, ref, k, ny, obs)


def sense_row(i, X, W, M, r, Dr, I, Z, C, CI, first, m):
    """Env i's measurement into ``M[i]``: its state with noise ``sigma Z[i]`` (clipped to the limits), the positions
    read by the encoder (link or motor side, quantised), the velocities estimated from them (backward difference
    over dt, low-passed) when asked, all through the ring of ``sensor_delay`` samples (``Dr[i]``, its head
    ``I[i, 2]``). ``first``: the episode's first measurement (the ring filled with it, the difference velocity 0).
    ``r``: env i's rig row; ``m``: scratch of the state's size."""
    nx = X.shape[1]
    nu = (W.shape[1] - 1 - 2 * ((CI.shape[0] - CI_FIXED) // 2)) // 5
    Qw, Rw, x_limit, u_max, sigma, out_idx, vel = task_views(C, CI, nx, nu)
    ny, dt = out_idx.shape[0], C[0]
    for q in range(nx):
        v = X[i, q]
        if CI[2] != 0:
            v = min(max(v + sigma[q] * Z[i, q], -x_limit[q]), x_limit[q])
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
        I[i, 2] = 0
    else:
        I[i, 2] = (I[i, 2] + 1) % depth
        for q in range(nx):
            Dr[i, I[i, 2], q] = m[q]
    oldest = (I[i, 2] + 1) % depth
    for q in range(nx):
        M[i, q] = Dr[i, oldest, q]


def episode_start(rows, X, W, M, R, Dr, I, Z, C, CI):
    """A new episode's step state for the envs ``rows`` (indices): the actuator at rest, no command yet (zero
    torque until the first is due), a flexible joint's motor at the link, time 0, the first measurement."""
    nx = X.shape[1]
    ny = (CI.shape[0] - CI_FIXED) // 2
    nu = (W.shape[1] - 1 - 2 * ny) // 5
    out_idx, vel = CI[CI_FIXED : CI_FIXED + ny], CI[CI_FIXED + ny : CI_FIXED + 2 * ny]
    for k in range(rows.shape[0]):
        i = rows[k]
        for q in range(W.shape[1]):
            W[i, q] = 0.0
        for j in range(nu):
            W[i, 3 * nu + j] = X[i, out_idx[j]]
            W[i, 4 * nu + j] = X[i, vel[j]]
        I[i, 0], I[i, 1] = 0, 0
        sense_row(i, X, W, M, R[i], Dr, I, Z, C, CI, True, np.empty(nx))


def truth_pieces(Q, I, c, k, nsub, h, latency, hold, lengths, commands):
    """Period k of an ideal env whose plant of truth steps outside the kernels (the arm's Pinocchio model): command
    c joins the queue of row 0 (due ``latency`` [s] later), and the period's pieces on the sub-step grid (size h)
    are written as ``lengths[m]`` [s] with the command held ``commands[m]`` (``hold``: the command held when the
    period starts, updated); returns their number. The same queue and split as ``period_step``."""
    grid = (float(k * nsub), 0.0, h, nsub, True, latency, h)
    enqueue(Q, I, 0, c, grid, h)
    sub, t, m = 0, 0.0, 0
    while sub < nsub:
        length, sub, t = next_piece(Q, I, 0, grid, hold, sub, t)
        lengths[m] = length
        for j in range(hold.shape[0]):
            commands[m, j] = hold[j]
        m += 1
    return m


def kernels_for(plant: PlantDefinition) -> types.SimpleNamespace:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


@njit(cache=True)
def draw_rows(S, active, R, Z, noisy):
    """The per-step draws of the envs of the bool mask ``active`` from their generator rows, in the single env's
    order: the period's jitter (a standard normal, if the rig has jitter), the overrun (two uniforms, if it has
    overruns), then the measurement noise (``Z[i]``: the noise, then the jitter, overrun and stretch draws)."""
    nx = Z.shape[1] - 3
    for i in range(active.shape[0]):
        if active[i]:
            if R[i, JIT] > 0.0:
                Z[i, nx] = streams.standard_normal(S, i)
            if R[i, OVR] > 0.0:
                Z[i, nx + 1] = streams.random(S, i)
                Z[i, nx + 2] = stretch_of(streams.random(S, i))
            if noisy:
                for j in range(nx):
                    Z[i, j] = streams.standard_normal(S, i)


@njit(cache=True)
def stretch_of(u01):
    """An overrun's stretch [periods] from a U(0, 1) number: U(OVERRUN)."""
    return rl.OVERRUN[0] + u01 * (rl.OVERRUN[1] - rl.OVERRUN[0])


class StepRows:
    """The compiled step's state of ``n`` envs of one task, and the typed facade of its kernels: the single env
    holds one row, the batch one per env (the same kernels, so the two agree bit for bit). The env keeps its
    plant's state X, params P, reference table and disturbance; the rows hold the rest:

    - ``R``: the rig of each env (``realism.to_row``; the ideal row without effects);
    - ``W``: the step's own state per env (the actuator's torque, the held and the previous command, a flexible
      joint's motor angle and speed, the last measured positions and velocity estimate, the plant's clock);
      ``M``: the measurement the agent sees;
    - ``Q``: the queued commands (due time [s], whole grid step, fraction, command), ``I``: per env its period,
      queue length, sensor ring head and whether it steps; ``Dr``: the sensor delay's ring;
    - ``Z``: the per-step draws (the measurement noise, the jitter and overrun draws);
    - ``C``, ``CI``: the task's constants (dt, sub-step, latency, weights, limits, noise; episode length, first
      disturbed period, noisy, sub-steps, output and velocity indices).

    Args:
        n: number of envs.
        env: the single env whose task and step plan (``TrackingEnv.kernel_plan``) the rows run.
    """

    def __init__(self, n: int, env: Any) -> None:
        task, plan = env.task, env.kernel_plan
        nx, nu, ny = task.nx, task.nu, task.ny
        self.nu, self.nx, self.ny, self.dt = nu, nx, ny, env.dt
        self.base, self.slots, self.low, self.high, self.kinds = plan
        self.R = np.tile(self.base, (n, 1))
        self.W, self.M = np.zeros((n, w_size(nu, ny))), np.zeros((n, nx))
        self._highest = self.base.copy()  # each slot's largest value in the family (sizes the queue and ring)
        self._highest[self.slots] = np.maximum(self._highest[self.slots], self.high)
        self.Q, self.I = np.zeros((n, 0, 3 + nu)), np.zeros((n, 4), dtype=np.int64)
        depth = int(self._highest[SDELAY]) + 1
        self.Dr, self.Z = np.zeros((n, depth, nx)), np.zeros((n, nx + 3))
        self.Z[:, nx + 1] = 1.0  # no overrun before the first draw
        h = env.dt / task.substeps
        self.C = np.concatenate(
            ([env.dt, h, 0.0], task.output_weights, task.input_weights, env._x_limit, task.u_max, env.measurement_noise)
        ).astype(np.float64)
        k_dist = env._k_dist if env._disturbed else np.iinfo(np.int64).max
        self.CI = np.concatenate(
            ([env.n_steps, k_dist, int(env._noisy), task.substeps], task.output_index, env.plant.velocity_index)
        ).astype(np.int64)
        self.set_latency(env.latency)
        self.kernels = kernels_for(env.plant)

    @property
    def K(self) -> np.ndarray:
        """Each env's period (a view)."""
        return self.I[:, 0]

    def set_latency(self, env_latency: float) -> None:
        """The env's latency of the next commands [s], with room in the command queue for every command still
        waiting at that latency plus the rig's largest (the queue keeps what it holds)."""
        self.C[2] = env_latency
        shortest = self.dt - 3.0 * self._highest[JIT]  # the shortest period the jitter allows (> 0)
        cap = int(np.ceil((env_latency + self._highest[LAT]) / shortest)) + 2
        if cap > self.Q.shape[1]:
            Q = np.zeros((self.Q.shape[0], cap, self.Q.shape[2]))
            Q[:, : self.Q.shape[1]] = self.Q
            self.Q = Q

    def step(self, X: np.ndarray, U: np.ndarray, P: np.ndarray, ref: np.ndarray, dist: np.ndarray, *,
             active: np.ndarray, obs: np.ndarray, flags: np.ndarray) -> None:  # fmt: skip
        """One period of the envs of the bool mask ``active`` (``period_step``), in place on X, into the observations
        ``obs`` and ``flags`` (per env: stage cost, saturated, diverged, truncated)."""
        self.I[:, 3] = active
        self.kernels.period_step(X, U, P, ref, dist, self.R, self.W, self.M, self.Q, self.I, self.Dr, self.Z, self.C,
                              self.CI, obs, flags)  # fmt: skip

    def start(self, rows: np.ndarray, X: np.ndarray) -> None:
        """A new episode's step state for the envs ``rows`` (indices) and their first measurement."""
        self.kernels.episode_start(rows, X, self.W, self.M, self.R, self.Dr, self.I, self.Z, self.C, self.CI)

    def observe(self, rows: np.ndarray, ref: np.ndarray, obs: np.ndarray) -> None:
        """The observations of the envs of the bool mask ``rows`` from their last measurement."""
        self.kernels.observe_rows(rows, self.M, ref, self.I, self.ny, obs)

    def pieces(self, u: np.ndarray, k: int, nsub: int, h: float, hold: np.ndarray, out: tuple) -> int:
        """Row 0's period k for a plant of truth outside the kernels (``truth_pieces``): the number of pieces
        written into ``out`` = (lengths, commands)."""
        return self.kernels.truth_pieces(self.Q, self.I, u, k, nsub, h, self.C[2], hold, *out)

    def draw(self, i: int, rng: np.random.Generator) -> None:
        """Row i's rig for a new episode from ``rng`` (the base, with each ranged slot drawn in order)."""
        self.R[i] = self.base
        for s, lo, hi, kind in zip(self.slots, self.low, self.high, self.kinds, strict=True):
            self.R[i, s] = rl.draw_value(rng.random(), lo, hi, kind)

    def draw_step(self, i: int, rng: np.random.Generator) -> None:
        """Row i's per-step draws from ``rng`` (``draw_rows``' order, without the noise)."""
        nx = self.nx
        if self.R[i, JIT] > 0.0:
            self.Z[i, nx] = rng.standard_normal()
        if self.R[i, OVR] > 0.0:
            self.Z[i, nx + 1] = rng.random()
            self.Z[i, nx + 2] = stretch_of(rng.random())

    def realism(self, i: int) -> rl.Realism:
        """Row i's rig as a ``Realism`` (what ``info["realism"]`` reports)."""
        return rl.from_row(self.R[i], self.nu)

"""Compiled RK4 integration and batched rollouts, written once and specialised for each plant.

A plant supplies one numba-compiled derivative ``deriv(x, u, p, out)`` (writes dx/dt into ``out``;
``p`` is the float vector of ``PlantParams.to_array()``). ``specialise(deriv)`` returns the kernels
below compiled for that derivative, so the integrator and the MPC hot path (a batch of constant-input
rollouts from one state) exist once for every plant, with no dispatch on a plant kind.

How the specialisation works: each template below is rebuilt as a new Python function whose globals
bind ``deriv`` (and its sibling templates) to the plant's versions, then compiled with
``numba.njit(cache=True)``. The compiled code is cached on disk like any numba function; the cache
name carries a hash of the plant module's source, so editing a plant recompiles its kernels, and
editing this file invalidates every plant's cache (numba checks this file's time stamp).
"""

from __future__ import annotations

import hashlib
import inspect
import sys
import types
from typing import Any

import numpy as np
from numba import njit

KERNELS = (
    "rk4_inplace",
    "rk4",
    "rollout_outputs",
    "pid_step",
    "closed_loop_rollouts",
    "input_gain",
    "reference_input_excess",
    "shooting_sensitivities",
    "observe_row",
    "batch_step",
    "observe_rows",
)
INLINED = ("rk4_inplace", "observe_row")


def deriv(x, u, p, out):  # pragma: no cover - replaced by the plant's derivative in every specialisation
    raise NotImplementedError


# -- templates (plain Python; compiled per plant by ``specialise``) ----------------------------------
def rk4_inplace(x, u, p, h, nsub, k1, k2, k3, k4, tmp):
    """``nsub`` classical RK4 steps of size h with u held, in place on x (k1..k4, tmp: scratch)."""
    n = x.shape[0]
    for _ in range(nsub):
        deriv(x, u, p, k1)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k1[i]
        deriv(tmp, u, p, k2)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k2[i]
        deriv(tmp, u, p, k3)
        for i in range(n):
            tmp[i] = x[i] + h * k3[i]
        deriv(tmp, u, p, k4)
        for i in range(n):
            x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


def rk4(x, u, p, h, nsub):
    """The state after ``nsub`` RK4 steps of size h with u held (zero-order hold), as a new array."""
    n = x.shape[0]
    out = x.copy()
    rk4_inplace(out, u, p, h, nsub, np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n))
    return out


def rollout_outputs(x0, U, p, h, nsub, nsteps, out_idx):
    """Outputs of ``len(U)`` constant-input rollouts from one state: shape (B, nsteps, ny).

    ``U[b]`` is held for all ``nsteps`` control periods of rollout b; entry [b, k] is the output after
    k + 1 periods. Non-finite values propagate (callers check).
    """
    B = U.shape[0]
    n = x0.shape[0]
    ny = out_idx.shape[0]
    Y = np.empty((B, nsteps, ny))
    k1, k2, k3, k4, tmp, x = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for bi in range(B):
        x[:] = x0
        u = U[bi]
        for k in range(nsteps):
            rk4_inplace(x, u, p, h, nsub, k1, k2, k3, k4, tmp)
            for j in range(ny):
                Y[bi, k, j] = x[out_idx[j]]
    return Y


def pid_step(x, r, out, vel, kp, ki, kd, integral, dt, u_max):
    """One discrete PID update per output/input channel: e = r - y, derivative on the measured velocity.

    Anti-windup by conditional integration: ``integral`` (updated in place) is frozen while the input
    saturates and the error would drive it further out. Returns the saturated input.
    """
    n = out.shape[0]
    u = np.empty(n)
    for i in range(n):
        e = r[i] - x[out[i]]
        integ = integral[i] + e * dt
        v = kp[i] * e + ki[i] * integ - kd[i] * x[vel[i]]
        ui = min(max(v, -u_max[i]), u_max[i])
        if ui == v or e * v < 0.0:
            integral[i] = integ
        u[i] = ui
    return u


def closed_loop_rollouts(x0, integral0, V, p, h, nsub, nsteps, out, vel, kp, ki, kd, dt, u_max):
    """Outputs (B, nsteps, ny) of the plant under the PID loop from state x0 and PID integral integral0,
    with setpoint V[b] held in rollout b (the PID acts once per control period dt)."""
    B, ny = V.shape[0], out.shape[0]
    Y = np.empty((B, nsteps, ny))
    n = x0.shape[0]
    k1, k2, k3, k4, tmp, x = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for b in range(B):
        x[:] = x0
        integral = integral0.copy()
        for k in range(nsteps):
            u = pid_step(x, V[b], out, vel, kp, ki, kd, integral, dt, u_max)
            rk4_inplace(x, u, p, h, nsub, k1, k2, k3, k4, tmp)
            for j in range(ny):
                Y[b, k, j] = x[out[j]]
    return Y


def input_gain(x, p, nu, vel):
    """B(x) = d(output acceleration)/du (ny x nu) by central differences of ``deriv`` about u = 0.

    Exact up to rounding for input-affine plants (y'' = a(x) + B(x) u), which all shipped plants are.
    """
    n = x.shape[0]
    f_plus = np.empty(n)
    f_minus = np.empty(n)
    u = np.zeros(nu)
    G = np.empty((vel.shape[0], nu))
    for k in range(nu):
        u[k] = 1.0
        deriv(x, u, p, f_plus)
        u[k] = -1.0
        deriv(x, u, p, f_minus)
        u[k] = 0.0
        for i in range(vel.shape[0]):
            G[i, k] = 0.5 * (f_plus[vel[i]] - f_minus[vel[i]])
    return G


def reference_input_excess(r_preview, dt, p, out, vel, nx, nu, u_max, n):
    """Share of the previewed samples k = 1..n whose feed-forward input exceeds the limits.

    The feed-forward input is the one that makes the output follow r exactly at sample k: from the state
    with outputs r_k, velocities r'_k and any other state 0, u = B^-1 (r''_k - a) with a the output
    acceleration at u = 0 and B = d(output acceleration)/du (central differences, as ``input_gain``);
    r' and r'' by central differences of the preview r_preview, which needs n + 2 rows. Allocation-free per
    sample and with a closed-form solve for one or two inputs (this runs every act of nMPC and SnMPC).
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


def shooting_sensitivities(x0, U, d, p, h, nsub, out, eps):
    """Single shooting along an input trajectory: the outputs and their Jacobian.

    From x0 with inputs U (N, nu) (plus the constant disturbance d on every input), returns the outputs
    Y (N, ny) after each period and G (N ny, N nu) with G[i ny + a, j nu + b] = d y_{i+1, a} / d u_{j, b}.
    Per period k the dynamics are linearised at (x_k, u_k) by forward differences of ``deriv``
    (A = df/dx, B = df/du, eps relative) and discretised as the RK4 step of that linear system:
    Phi_k = T^nsub, Gamma_k = (T^(nsub-1) + ... + I) S with T = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24,
    S = h (I + hA/2 + (hA)^2/6 + (hA)^3/24) B. This is the exact Jacobian of the RK4 step for a linear
    plant and a frozen-Jacobian approximation of it otherwise (Gauss-Newton needs no more); G follows by
    the forward sensitivity recursion, allocation-free.
    """
    N, nu = U.shape
    nx, ny = x0.shape[0], out.shape[0]
    Phi = np.empty((N, nx, nx))
    Gam = np.empty((N, nx, nu))
    Y = np.empty((N, ny))
    k1, k2, k3, k4, tmp_x = np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx)
    x = x0.copy()
    up = np.empty(nu)
    f0 = np.empty(nx)
    fp = np.empty(nx)
    xp = np.empty(nx)
    A = np.empty((nx, nx))
    B = np.empty((nx, nu))
    P = np.empty((nx, nx))  # powers of hA
    T = np.empty((nx, nx))
    Q = np.empty((nx, nx))  # I + hA/2 + (hA)^2/6 + (hA)^3/24
    tmp = np.empty((nx, nx))
    S = np.empty((nx, nu))
    SG = np.empty((nx, nu))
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
        for i in range(nx):
            k1[i] = f0[i]
            tmp_x[i] = x[i] + 0.5 * h * f0[i]
        deriv(tmp_x, up, p, k2)
        for i in range(nx):
            tmp_x[i] = x[i] + 0.5 * h * k2[i]
        deriv(tmp_x, up, p, k3)
        for i in range(nx):
            tmp_x[i] = x[i] + h * k3[i]
        deriv(tmp_x, up, p, k4)
        for i in range(nx):
            x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if nsub > 1:
            rk4_inplace(x, up, p, h, nsub - 1, k1, k2, k3, k4, tmp_x)
        for a in range(ny):
            Y[k, a] = x[out[a]]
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
    return Y, G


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
    saturated at ``u_max``, plus ``dist`` from period ``k_dist`` on, held over ``nsub`` RK4 steps of size h
    with the params ``P[i]``, in place on ``X[i]``; with ``delay >= 0`` (a latency of ``delay`` sub-steps)
    sub-step s of the episode applies the input computed at period (s - delay) // nsub (zero before the first
    one), kept in the ring ``U_hist[i]``. Then the period counter ``K[i]`` advances and ``cost[i]`` (the stage
    cost at the new time against ``ref[i]``, the flattened reference table), ``sat[i]`` (any input
    saturated), ``div[i]`` (state out of bounds or non-finite: it is then clipped into the bounds, NaN to 0)
    and ``trunc[i]`` (K >= n_steps) are written, and the observation (``observe_row``). The same arithmetic
    as the single env (``TrackingEnv.step``), so a batch reproduces it bit for bit. Rows are copied into
    scratch vectors rather than viewed (a view per env and step costs more than a cheap plant's RK4).
    """
    N, n = X.shape
    nu = U.shape[1]
    ny = out_idx.shape[0]
    m = U_hist.shape[1]
    k1, k2, k3, k4, tmp, x = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    p = np.empty(P.shape[1])
    u, ua = np.empty(nu), np.empty(nu)
    for i in range(N):
        if not active[i]:
            continue
        s = False
        for j in range(nu):
            v = U[i, j]
            if v > u_max[j]:
                v, s = u_max[j], True
            elif v < -u_max[j]:
                v, s = -u_max[j], True
            u[j] = v
        for j in range(n):
            x[j] = X[i, j]
        for j in range(p.shape[0]):
            p[j] = P[i, j]
        k = K[i]
        disturbed = k >= k_dist
        if delay < 0:  # no latency
            for j in range(nu):
                ua[j] = u[j] + dist[j] if disturbed else u[j]
            rk4_inplace(x, ua, p, h, nsub, k1, k2, k3, k4, tmp)
        else:  # the input applied at each sub-step (the single env's pending inputs, for a constant latency)
            for j in range(nu):
                U_hist[i, k % m, j] = u[j]
            for sub in range(nsub):
                g = k * nsub + sub - delay
                for j in range(nu):
                    held = U_hist[i, (g // nsub) % m, j] if g >= 0 else 0.0
                    ua[j] = held + dist[j] if disturbed else held + 0.0
                rk4_inplace(x, ua, p, h, 1, k1, k2, k3, k4, tmp)
        k += 1
        K[i] = k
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
        for j in range(n):
            X[i, j] = x[j]
        c = 0.0
        for j in range(ny):
            e = x[out_idx[j]] - ref[i, k * ny + j]
            c += Q[j] * e * e
        for j in range(nu):
            c += R[j] * u[j] * u[j]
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


_CACHE: dict[Any, types.SimpleNamespace] = {}


def specialise(plant_deriv: Any) -> types.SimpleNamespace:
    """The kernels of this module compiled for one plant's derivative (an ``njit`` function).

    Returns a namespace with ``deriv`` and every name in ``KERNELS``; the same object for the same
    derivative (compiled lazily by numba on first call; ``Model.warm_up`` calls each once).
    """
    if plant_deriv in _CACHE:
        return _CACHE[plant_deriv]
    py = getattr(plant_deriv, "py_func", None)
    if py is None:
        raise ValueError(f"a plant's deriv must be a numba.njit function, got {plant_deriv!r}")
    module = sys.modules.get(py.__module__)
    try:
        source = inspect.getsource(module) if module is not None else ""
    except (OSError, TypeError):  # e.g. defined interactively: no file to hash, hash the bytecode
        source = ""
    tag = hashlib.sha256(source.encode() + py.__code__.co_code).hexdigest()[:16]
    prefix = "".join(c if c.isalnum() else "_" for c in f"{py.__module__}_{py.__name__}")
    namespace = dict(globals())
    namespace["deriv"] = plant_deriv
    out = types.SimpleNamespace(deriv=plant_deriv)
    for name in KERNELS:
        template = globals()[name]
        fn = types.FunctionType(template.__code__, namespace, name, template.__defaults__)
        fn.__qualname__ = f"{name}__{prefix}_{tag}"  # the numba cache file name: one per plant and source
        fn.__doc__ = template.__doc__
        # the RK4 stage is inlined into its callers (measured 1.8x faster rollouts than a call per period)
        compiled = njit(cache=True, nogil=True, inline="always" if name in INLINED else "never")(fn)
        namespace[name] = compiled
        setattr(out, name, compiled)
    _CACHE[plant_deriv] = out
    return out

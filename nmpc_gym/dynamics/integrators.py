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

KERNELS = ("rk4_inplace", "rk4", "rollout_outputs", "pid_step", "closed_loop_rollouts", "input_gain",
           "reference_input_excess")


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
    s = np.empty((5, x.shape[0]))
    out = x.copy()
    rk4_inplace(out, u, p, h, nsub, s[0], s[1], s[2], s[3], s[4])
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
    s = np.empty((6, n))
    x = s[5]
    for bi in range(B):
        x[:] = x0
        u = U[bi]
        for k in range(nsteps):
            rk4_inplace(x, u, p, h, nsub, s[0], s[1], s[2], s[3], s[4])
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
    s = np.empty((6, x0.shape[0]))
    x = s[5]
    for b in range(B):
        x[:] = x0
        integral = integral0.copy()
        for k in range(nsteps):
            u = pid_step(x, V[b], out, vel, kp, ki, kd, integral, dt, u_max)
            rk4_inplace(x, u, p, h, nsub, s[0], s[1], s[2], s[3], s[4])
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


def reference_input_excess(R, dt, p, out, vel, nx, nu, u_max, n):
    """Share of the previewed samples k = 1..n whose feed-forward input exceeds the limits.

    The feed-forward input is the one that makes the output follow r exactly at sample k: from the state
    with outputs r_k, velocities r'_k and any other state 0, u = B^-1 (r''_k - a) with a the output
    acceleration at u = 0 and B = d(output acceleration)/du (central differences, as ``input_gain``);
    r' and r'' by central differences of the preview R, which needs n + 2 rows. Allocation-free per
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
            x[out[j]] = R[k, j]
            x[vel[j]] = (R[k + 1, j] - R[k - 1, j]) / (2.0 * dt)
        deriv(x, u, p, f0)
        for i in range(nu):
            u[i] = 1.0
            deriv(x, u, p, fp)
            u[i] = -1.0
            deriv(x, u, p, fm)
            u[i] = 0.0
            for j in range(ny):
                B[j, i] = 0.5 * (fp[vel[j]] - fm[vel[j]])
        for j in range(ny):
            acc[j] = (R[k + 1, j] - 2.0 * R[k, j] + R[k - 1, j]) / (dt * dt) - f0[vel[j]]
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
        compiled = njit(cache=True, nogil=True)(fn)
        namespace[name] = compiled
        setattr(out, name, compiled)
    _CACHE[plant_deriv] = out
    return out

"""Compiled RK4 integration and batched rollouts, written once, and ``specialise``, which compiles kernel
templates for each plant.

A plant supplies one numba-compiled derivative ``deriv(x, u, p, out)`` (writes dx/dt into ``out``;
``p`` is the float vector of ``PlantParams.to_array()``). ``specialise(deriv)`` returns the kernels
below compiled for that derivative, so the integrator and the MPC hot path (a batch of constant-input
rollouts from one state) exist once for every plant, with no dispatch on a plant kind.

Kernels belong to their owners: this module holds only the integrators (RK4, constant-input rollouts, the
input gain B(x)). A module with kernels of its own (a controller's in ``agents/``, the env step in
``nmpc_gym.envs.step``) writes them there as templates: plain functions calling ``deriv`` and this module's
templates (imported by name, ``from nmpc_gym.dynamics.integrators import deriv, rk4_inplace``) or another
owner's, names them in a module-level ``KERNELS`` (and those to inline into their callers in ``INLINED``), and
compiles them with ``specialise(plant.deriv, __name__)``.

How the specialisation works: each template of the owner module is rebuilt as a new Python function whose
globals are the module's, with ``deriv`` bound to the plant's derivative and every template it calls (the
owner's own, this module's, another owner's) bound to its version compiled for the same plant, then compiled
with ``numba.njit(cache=True)``. The compiled code is cached on disk like any numba function; the cache name
carries a hash of the plant module's source and of the sources of the other template modules the owner's
kernels call (numba itself only checks the time stamp of the owner's file), so editing a plant or an
integrator recompiles the kernels built on it.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import sys
import types
from typing import Any

import numpy as np
from numba import njit

KERNELS = ("rk4_advance", "rk4_inplace", "rk4", "rollout_outputs", "input_gain")
INLINED = ("rk4_advance", "rk4_inplace")


def deriv(x, u, p, out):  # pragma: no cover - replaced by the plant's derivative in every specialisation
    raise NotImplementedError


# -- templates (plain Python; compiled per plant by ``specialise``) ----------------------------------
def rk4_advance(x, u, p, h, k1, k2, k3, k4, tmp):
    """One classical RK4 step of size h with u held, in place on x, whose first stage ``k1`` = f(x, u) is given
    (k2..k4, tmp: scratch); a caller that has evaluated f(x, u) already saves one ``deriv``."""
    n = x.shape[0]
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


def rk4_inplace(x, u, p, h, nsub, k1, k2, k3, k4, tmp):
    """``nsub`` classical RK4 steps of size h with u held, in place on x (k1..k4, tmp: scratch)."""
    for _ in range(nsub):
        deriv(x, u, p, k1)
        rk4_advance(x, u, p, h, k1, k2, k3, k4, tmp)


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


_CACHE: dict[tuple[str, Any], types.SimpleNamespace] = {}


def template_names(module: types.ModuleType) -> tuple[str, ...]:
    """The kernel templates of an owner module (its ``KERNELS``), checked to be plain functions of it."""
    names = getattr(module, "KERNELS", None)
    if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
        raise ValueError(
            f"module {module.__name__!r} has no kernel templates: it must name them in a module-level KERNELS "
            f"tuple of strings, got {names!r}"
        )
    bad = [n for n in names if n in ("deriv", "tag") or not isinstance(getattr(module, n, None), types.FunctionType)]
    if bad:
        raise ValueError(
            f"KERNELS of module {module.__name__!r} names {bad}, which are not plain functions of it "
            "(or are reserved: deriv, tag)"
        )
    return names


def _template_owner(value: Any) -> str | None:
    """The module whose template ``value`` is (a function named in its module's ``KERNELS``), else None."""
    if not isinstance(value, types.FunctionType):
        return None
    module = sys.modules.get(value.__module__)
    if module is None or value.__name__ not in getattr(module, "KERNELS", ()):
        return None
    return value.__module__ if getattr(module, value.__name__) is value else None


def _source(module: types.ModuleType | None) -> bytes:
    try:
        return inspect.getsource(module).encode() if module is not None else b""
    except (OSError, TypeError):  # e.g. defined interactively: no file to hash (the bytecode is hashed too)
        return b""


def specialise(plant_deriv: Any, owner: str = __name__) -> types.SimpleNamespace:
    """The kernel templates of the module ``owner`` (this one by default) compiled for one plant's derivative.

    Args:
        plant_deriv: the plant's ``deriv`` (a ``numba.njit`` function).
        owner: the name of the module that owns the templates (they are listed in its ``KERNELS``).

    Returns:
        A namespace with ``deriv``, ``tag`` (the hash in the kernels' cache names) and every name in the owner's
        ``KERNELS``; the same object for the same
        derivative and owner (compiled lazily by numba on first call: ``Model.warm_up`` and the agents'
        construction call each kernel they use once).

    Raises:
        ValueError: ``plant_deriv`` is not an njit function, or ``owner`` names no module with templates.
    """
    key = (owner, plant_deriv)
    if key in _CACHE:
        return _CACHE[key]
    py = getattr(plant_deriv, "py_func", None)
    if py is None:
        raise ValueError(f"a plant's deriv must be a numba.njit function, got {plant_deriv!r}")
    try:
        module = importlib.import_module(owner)
    except ImportError as exc:
        raise ValueError(f"owner must name an importable module with kernel templates, got {owner!r}") from exc
    names = template_names(module)
    namespace = dict(vars(module))
    namespace["deriv"] = plant_deriv
    sources = [_source(sys.modules.get(py.__module__)), py.__code__.co_code]
    for name, value in vars(module).items():  # templates of other modules: their versions for this plant
        other = _template_owner(value)
        if other is not None and other != owner:
            kernels = specialise(plant_deriv, other)
            namespace[name] = getattr(kernels, value.__name__)
            sources += [_source(sys.modules[other]), kernels.tag.encode()]  # and what that module builds on
    tag = hashlib.sha256(b"".join(sources)).hexdigest()[:16]
    prefix = "".join(c if c.isalnum() else "_" for c in f"{py.__module__}_{py.__name__}")
    inlined = getattr(module, "INLINED", ())
    out = types.SimpleNamespace(deriv=plant_deriv, tag=tag)
    for name in names:
        template = getattr(module, name)
        fn = types.FunctionType(template.__code__, namespace, name, template.__defaults__)
        fn.__qualname__ = f"{name}__{prefix}_{tag}"  # the numba cache file name: one per plant and source
        fn.__doc__ = template.__doc__
        # the RK4 stage is inlined into its callers (measured 1.8x faster rollouts than a call per period)
        compiled = njit(cache=True, nogil=True, inline="always" if name in inlined else "never")(fn)
        namespace[name] = compiled
        setattr(out, name, compiled)
    _CACHE[key] = out
    return out

"""What a lab rig measures and does that the ideal simulation does not: the ``Realism`` effects, the rig families
drawn from documented ranges (``RigSpec``), and each effect's small pure kernel.

An env's ``realism=`` keyword takes a ``Realism`` (one rig), a ``RigSpec``'s family (a rig drawn per episode from
its ranges by the env's generator, as references are) or a preset name (``PRESETS``: "ideal", "lab", "harsh",
"flexible" and "rig", the plant's family). Every effect is off by default, and an env without effects steps
exactly as before (bit for bit). The envs' compiled step (``nmpc_gym.envs.step``) applies the effects in this order:

1. the command (the saturated action) on the computer: rate limit, DAC resolution, dead zone;
2. timing: the command waits ``latency`` (plus the env's own ``latency``) before it is applied, exactly (the
   integration is split at the switching instant); the plant integrates over a period drawn around dt (``jitter``,
   ``overrun_probability``); the controller's dt and clock stay nominal;
3. the actuator: first-order lag (the current loop), torque gain, the motor's torque-speed line;
4. the plant of truth with what the model lacks: Stribeck and viscous friction, reflected rotor inertia
   (``armature``), and a flexible joint with backlash (a motor-side state per joint: the truth has more states than
   the model);
5. sensing: encoder quantisation of the positions (link or motor side), velocities estimated from the measured
   positions (backward difference, optionally low-pass filtered) instead of the true ones, the measurement
   delayed by ``sensor_delay`` samples.

The joints are the plant's outputs (``output_index``) with their velocities (``velocity_index``); input j is joint
j's torque. Plants without a ``rig`` record (Van der Pol, an electrical oscillator; a user's plant) accept the
sensing and timing effects only.

Sources of the ranges: ``docs/rig_sources.md`` names, field by field and plant by plant, the datasheets,
identification papers and real-time loop measurements each range comes from (Quanser QUBE-Servo 3 / SRV02,
strain-wave and planetary gears, the CICESE, Franka and eRob80 friction and inertia identifications, ros2_control and
EtherCAT jitter), and marks what is inferred.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from nmpc_gym import validation

VELOCITY_MODES = ("true", "difference")  # what the observation's velocities are
ENCODER_SIDES = ("link", "motor")  # where the encoder sits (differs only with a flexible joint)
TIMING = ("latency", "jitter", "overrun_probability", "sensor_delay")
SENSING = ("encoder_counts", "encoder_side", "velocity", "velocity_cutoff", "sensor_delay")
ACTUATOR = ("torque_gain", "actuator_lag", "rate_limit", "input_resolution", "dead_zone", "no_load_speed")
PLANT_SIDE = ("coulomb", "static_ratio", "stribeck_velocity", "viscous", "armature", "stiffness", "joint_damping",
              "backlash")  # fmt: skip
PER_JOINT = ("coulomb", "viscous", "armature", "stiffness", "joint_damping", "backlash")  # one value per input
# the effects a plant without a rig record (no joints) accepts
JOINTLESS = ("encoder_counts", "velocity", "velocity_cutoff", "sensor_delay", "latency", "jitter",
             "overrun_probability", "max_substep")  # fmt: skip
OVERRUN = (1.0, 3.0)  # an overrun stretches the period by U(1, 3) periods


@dataclass(frozen=True)
class Realism:
    """One rig: every effect a real lab setup adds to the ideal plant, each off by default.

    Fields in ``PER_JOINT`` take one value for every joint or a tuple with one per joint (input). Units are SI;
    "of u_max" means a fraction of the input limit.
    """

    # actuator
    torque_gain: float = 1.0  # applied / commanded torque [-] (a torque-constant error), > 0
    actuator_lag: float = 0.0  # time constant of the current (torque) loop, first order [s]
    rate_limit: float = 0.0  # largest change of the command per second [u_max / s]; 0: none
    input_resolution: float = 0.0  # DAC / PWM quantum of the command [of u_max]; 0: exact
    dead_zone: float = 0.0  # half-width of the band around zero that produces no torque [of u_max]
    no_load_speed: float = 0.0  # the motor's torque-speed line: no torque left at this joint speed [rad/s]; 0: none
    # friction the model lacks (on the joint, or on the motor side of a flexible joint)
    coulomb: float | tuple[float, ...] = 0.0  # Coulomb friction [N m]
    static_ratio: float = 1.0  # breakaway (static) over Coulomb friction [-], >= 1
    stribeck_velocity: float = 0.1  # Stribeck velocity: where friction falls from static to Coulomb [rad/s]
    friction_smoothing: float = 0.005  # velocity scale of the tanh smoothing the friction's sign [rad/s], << stribeck
    viscous: float | tuple[float, ...] = 0.0  # viscous friction [N m s / rad]
    # transmission
    armature: float | tuple[float, ...] = 0.0  # reflected rotor inertia [kg m^2] (the motor side of a flexible joint)
    stiffness: float | tuple[float, ...] = 0.0  # joint stiffness between motor and link [N m / rad]; 0: rigid
    joint_damping: float | tuple[float, ...] = 0.0  # damping of the joint's spring [N m s / rad]
    backlash: float | tuple[float, ...] = 0.0  # total play of the transmission [rad] (needs a stiffness)
    # sensing
    encoder_counts: float = 0.0  # encoder counts per revolution (per 2 pi of the position); 0: exact positions
    encoder_side: str = "link"  # "link" or "motor" (the motor side of a flexible joint)
    velocity: str = "true"  # "true" velocities, or "difference": backward difference of the measured positions
    velocity_cutoff: float = 0.0  # first-order low-pass of the difference velocity [Hz]; 0: raw difference
    sensor_delay: int = 0  # the observed state is this many samples old [samples]
    # timing
    latency: float = 0.0  # sense-to-torque delay [s], exact, added to the env's latency
    jitter: float = 0.0  # standard deviation of the period the plant integrates over [s], clipped at 3 sigma
    overrun_probability: float = 0.0  # chance per step that the period is stretched by U(1, 3) periods [-]
    max_substep: float = 0.0  # largest physics sub-step [s]; 0: the env's sub-step (1 ms or less if flexible)

    def effects(self) -> tuple[str, ...]:
        """The fields that differ from the ideal value (the effects that are on)."""
        ideal = Realism()

        def on(name: str) -> bool:
            v, off = getattr(self, name), getattr(ideal, name)
            return any(x != off for x in v) if isinstance(v, (tuple, list, np.ndarray)) else bool(v != off)

        return tuple(f.name for f in dataclasses.fields(self) if on(f.name))


IDEAL = Realism()
FIELDS = tuple(f.name for f in dataclasses.fields(Realism))
SCALARS = tuple(n for n in FIELDS if n not in PER_JOINT)
_CODES = {"encoder_side": ENCODER_SIDES, "velocity": VELOCITY_MODES}
# units and valid ranges of the fields (the env docs' table is generated from these)
UNITS = {
    "torque_gain": "-", "actuator_lag": "s", "rate_limit": "u_max/s", "input_resolution": "of u_max",
    "dead_zone": "of u_max", "no_load_speed": "rad/s", "coulomb": "N m", "static_ratio": "-",
    "stribeck_velocity": "rad/s", "friction_smoothing": "rad/s", "viscous": "N m s/rad", "armature": "kg m^2",
    "stiffness": "N m/rad", "joint_damping": "N m s/rad", "backlash": "rad", "encoder_counts": "counts/rev",
    "encoder_side": "", "velocity": "", "velocity_cutoff": "Hz", "sensor_delay": "samples", "latency": "s",
    "jitter": "s", "overrun_probability": "-", "max_substep": "s",
}  # fmt: skip
RANGES = {
    "torque_gain": "> 0", "actuator_lag": ">= 0", "rate_limit": ">= 0", "input_resolution": "[0, 1)",
    "dead_zone": "[0, 1)", "no_load_speed": ">= 0", "coulomb": ">= 0", "static_ratio": ">= 1",
    "stribeck_velocity": "> 0", "friction_smoothing": "> 0", "viscous": ">= 0", "armature": ">= 0",
    "stiffness": ">= 0", "joint_damping": ">= 0", "backlash": ">= 0, needs stiffness > 0",
    "encoder_counts": "0 or >= 4", "encoder_side": "link, motor", "velocity": "true, difference",
    "velocity_cutoff": "[0, 1 / (2 dt))", "sensor_delay": "integer >= 0", "latency": ">= 0",
    "jitter": "[0, dt / 3)", "overrun_probability": "[0, 1]", "max_substep": ">= 0",
}  # fmt: skip


@dataclass(frozen=True)
class RigSpec:
    """A plant's rig record: the effects it takes, named rigs and the family the rig ids draw from.

    Args:
        lab: one mid-severity rig (the ranges' default column).
        harsh: a rig at the hard end of the ranges.
        flexible: the geared variant: flexible joints with backlash (needs a sub-step of 1 ms or less).
        ranges: ``{field: (low, high)}`` or, for a per-joint field, ``((low, high) per joint)``: the family a rig
            id draws per episode, uniformly (log-uniformly for the fields of ``log``) on top of ``lab``;
            ``encoder_counts`` and ``sensor_delay`` are rounded to integers.
        log: the fields drawn log-uniformly (they span a decade or more).
        sources: ``{field: source}``, where the range comes from (shown on the sim-to-real page).
    """

    lab: Realism
    harsh: Realism
    flexible: Realism
    ranges: Mapping[str, Any]
    log: tuple[str, ...] = ()
    sources: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RigFamily:
    """Rigs drawn per episode: ``base`` with the fields of ``ranges`` drawn (see ``RigSpec.ranges``)."""

    base: Realism
    ranges: Mapping[str, Any]
    log: tuple[str, ...] = ()


PRESETS = ("ideal", "lab", "harsh", "flexible", "rig")


# -- validation and packing (the compiled kernels read a float row) ---------------------------------------------
def per_joint(name: str, value: Any, nu: int) -> tuple[float, ...]:
    """A per-joint field as one float per joint (a scalar is broadcast)."""
    if isinstance(value, (tuple, list, np.ndarray)):
        if len(value) != nu:
            raise ValueError(f"realism.{name} takes one value or {nu} (one per joint), got {value!r}")
        return tuple(float(validation.real(f"realism.{name}", v)) for v in value)
    return (float(validation.real(f"realism.{name}", value)),) * nu


def check(realism: Realism, plant: Any, dt: float) -> Realism:
    """``realism`` validated for a plant and control period (per-joint fields as tuples); raises with the bad value
    and the valid range."""
    if not isinstance(realism, Realism):
        raise ValueError(f"realism must be a nmpc_gym.realism.Realism, got {realism!r}")
    nu = plant.nu
    values: dict[str, Any] = {
        n: per_joint(n, getattr(realism, n), nu) if n in PER_JOINT else getattr(realism, n) for n in FIELDS
    }
    for name, choices in _CODES.items():
        if values[name] not in choices:
            raise ValueError(f"realism.{name} must be one of {list(choices)}, got {values[name]!r}")
    for name in FIELDS:
        if name in _CODES:
            continue
        v = values[name]
        if name not in PER_JOINT and isinstance(v, (tuple, list, np.ndarray)):
            raise ValueError(f"realism.{name} is one number for the rig ({RANGES[name]}), got {v!r}")
        for x in v if isinstance(v, tuple) else (v,):
            if not (
                isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
            ) or not math.isfinite(x):
                raise ValueError(f"realism.{name} must be a finite number ({RANGES[name]}), got {v!r}")
            if _out_of_range(name, float(x), dt):
                raise ValueError(f"realism.{name} must be {RANGES[name].replace('dt', f'dt = {dt}')}, got {v!r}")
    if values["sensor_delay"] != int(values["sensor_delay"]):
        raise ValueError(f"realism.sensor_delay must be an integer >= 0, got {values['sensor_delay']!r}")
    for j in range(nu):
        if values["backlash"][j] > 0 and values["stiffness"][j] == 0:
            raise ValueError(
                f"realism.backlash of joint {j} needs a stiffness > 0 (the stiffness of the contact); "
                f"got backlash {values['backlash']} with stiffness {values['stiffness']}"
            )
        if values["stiffness"][j] > 0 and values["armature"][j] == 0:
            raise ValueError(
                f"a flexible joint {j} (stiffness {values['stiffness'][j]}) needs the motor-side inertia: "
                f"realism.armature > 0, got {values['armature']}"
            )
    if values["velocity_cutoff"] > 0 and values["velocity"] != "difference":
        raise ValueError("realism.velocity_cutoff filters the difference velocity: set velocity='difference'")
    if values["encoder_side"] == "motor" and not any(k > 0 for k in values["stiffness"]):
        raise ValueError("realism.encoder_side='motor' differs from 'link' only with a flexible joint (stiffness > 0)")
    if values["velocity"] == "difference" and len(plant.velocity_index) != plant.ny:
        raise ValueError(
            f"realism.velocity='difference' estimates one velocity per output; the {plant.name!r} plant has "
            f"{plant.ny} outputs and velocities {plant.velocity_index}"
        )
    on = Realism(**values).effects()
    rig = getattr(plant, "rig", None)
    if rig is None:
        bad = [n for n in on if n not in JOINTLESS]
        if bad:
            raise ValueError(
                f"the {plant.name!r} plant has no joints for the effects {bad} (no rig record); it takes "
                f"{list(JOINTLESS)}"
            )
    return Realism(**values)


def _out_of_range(name: str, x: float, dt: float) -> bool:
    if name in ("torque_gain", "stribeck_velocity", "friction_smoothing"):
        return not x > 0
    if name == "static_ratio":
        return not x >= 1
    if name in ("input_resolution", "dead_zone"):
        return not 0 <= x < 1
    if name == "encoder_counts":
        return not (x == 0 or x >= 4)
    if name == "velocity_cutoff":
        return not 0 <= x < 0.5 / dt
    if name == "jitter":
        return not 0 <= x < dt / 3
    if name == "overrun_probability":
        return not 0 <= x <= 1
    return not x >= 0


def layout(nu: int) -> dict[str, int]:
    """{field: first slot} of the float row the kernels read: scalars, then ``nu`` slots per per-joint field."""
    slots = {n: k for k, n in enumerate(SCALARS)}
    for k, n in enumerate(PER_JOINT):
        slots[n] = len(SCALARS) + k * nu
    return slots


def row_size(nu: int) -> int:
    return len(SCALARS) + len(PER_JOINT) * nu


def to_row(realism: Realism, nu: int) -> np.ndarray:
    """A validated ``Realism`` as the float row of the kernels (``layout``; the string fields as their index)."""
    row = np.zeros(row_size(nu))
    slots = layout(nu)
    for n in FIELDS:
        v = getattr(realism, n)
        if n in _CODES:
            row[slots[n]] = _CODES[n].index(v)
        elif n in PER_JOINT:
            row[slots[n] : slots[n] + nu] = per_joint(n, v, nu)
        else:
            row[slots[n]] = v
    return row


def from_row(row: np.ndarray, nu: int) -> Realism:
    """The ``Realism`` of a kernel row (what ``info["realism"]`` reports)."""
    slots = layout(nu)
    values: dict[str, Any] = {}
    for n in FIELDS:
        s = slots[n]
        if n in _CODES:
            values[n] = _CODES[n][int(row[s])]
        elif n in PER_JOINT:
            values[n] = tuple(float(v) for v in row[s : s + nu])
        elif n == "sensor_delay":
            values[n] = int(row[s])
        else:
            values[n] = float(row[s])
    return Realism(**values)


def family_plan(
    family: RigFamily, plant: Any, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(base row, slots, low, high, kind) of a family's draws, one entry per drawn slot in field then joint order;
    kind 0 uniform, 1 log-uniform, 2 uniform rounded to an integer. Both ends of every range are validated."""
    nu = plant.nu
    base = check(family.base, plant, dt)
    slots, lows, highs, kinds = [], [], [], []
    lay = layout(nu)
    corners: list[dict[str, Any]] = [{}, {}]
    for name in FIELDS:
        if name not in family.ranges:
            continue
        spec = family.ranges[name]
        if name in _CODES:
            raise ValueError(f"realism ranges: {name!r} is a choice, not a number; set it in the base Realism")
        pairs = _pairs(name, spec, nu if name in PER_JOINT else 1)
        for j, (lo, hi) in enumerate(pairs):
            if not lo <= hi:
                raise ValueError(f"realism ranges: {name!r} needs low <= high, got {spec!r}")
            if name in family.log and not lo > 0:
                raise ValueError(f"realism ranges: {name!r} is drawn log-uniformly and needs low > 0, got {spec!r}")
            slots.append(lay[name] + j)
            lows.append(lo)
            highs.append(hi)
            kinds.append(2 if name in ("encoder_counts", "sensor_delay") else 1 if name in family.log else 0)
        for c, corner in enumerate(corners):
            vals = tuple(p[c] for p in pairs)
            corner[name] = vals if name in PER_JOINT else vals[0]
    unknown = sorted(set(family.ranges) - set(FIELDS))
    if unknown:
        raise ValueError(f"realism ranges: unknown fields {unknown}; valid: {list(FIELDS)}")
    for corner in corners:
        if "sensor_delay" in corner:
            corner["sensor_delay"] = int(round(corner["sensor_delay"]))
        check(dataclasses.replace(base, **corner), plant, dt)
    return (
        to_row(base, nu),
        np.array(slots, dtype=np.int64),
        np.array(lows, dtype=np.float64),
        np.array(highs, dtype=np.float64),
        np.array(kinds, dtype=np.int64),
    )


def _pairs(name: str, spec: Any, n: int) -> list[tuple[float, float]]:
    try:
        if n > 1 and isinstance(spec[0], (tuple, list)):
            if len(spec) != n:
                raise ValueError
            return [(float(a), float(b)) for a, b in spec]
        lo, hi = spec
        return [(float(lo), float(hi))] * n
    except (TypeError, ValueError):
        raise ValueError(
            f"realism ranges: {name!r} takes (low, high)"
            + (f" or {n} such pairs (one per joint)" if n > 1 else "")
            + f", got {spec!r}"
        ) from None


def from_dict(d: Mapping[str, Any]) -> Realism | RigFamily:
    """A ``Realism`` from its fields, or a ``RigFamily`` from ``{"base": fields, "ranges": ..., "log": [...]}``
    (JSON values: lists for tuples), as a run directory's ``env_options`` give them."""
    d = dict(d)
    if "ranges" in d:
        unknown = sorted(set(d) - {"base", "ranges", "log"})
        if unknown:
            raise ValueError(f"a realism family takes 'base', 'ranges' and 'log', got {unknown}")
        ranges = {k: _tuples(v) for k, v in dict(d["ranges"]).items()}
        return RigFamily(from_dict(d.get("base", {})), ranges, tuple(d.get("log", ())))  # type: ignore[arg-type]
    unknown = sorted(set(d) - set(FIELDS))
    if unknown:
        raise ValueError(f"unknown realism fields {unknown}; valid: {list(FIELDS)}")
    return Realism(**{k: _tuples(v) for k, v in d.items()})


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, (list, tuple)) else v


def resolve(value: Any, plant: Any) -> Realism | RigFamily | None:
    """The ``realism=`` keyword as a ``Realism``, a ``RigFamily`` or None (ideal): presets by name, a dict by
    ``from_dict``."""
    if value is None or isinstance(value, (Realism, RigFamily)):
        return value
    if isinstance(value, Mapping):
        return from_dict(value)
    if isinstance(value, str):
        if value not in PRESETS:
            raise ValueError(f"unknown realism preset {value!r}; valid: {list(PRESETS)}, or a Realism / RigFamily")
        if value == "ideal":
            return IDEAL
        rig = getattr(plant, "rig", None)
        if rig is None:
            raise ValueError(f"the {plant.name!r} plant has no rig record, so no {value!r} preset; valid: ['ideal']")
        if value == "rig":
            return RigFamily(rig.lab, rig.ranges, rig.log)
        return getattr(rig, value)
    raise ValueError(
        f"realism must be None, a preset name {list(PRESETS)}, a Realism, a RigFamily or a dict of either, "
        f"got {value!r}"
    )


# -- the pure kernels of the effects (plant-independent; the rig step in nmpc_gym.envs.step composes them) -----
@njit(cache=True)
def quantise(x, quantum):
    """x rounded to the nearest multiple of ``quantum`` (> 0; 0: x unchanged)."""
    if quantum <= 0.0:
        return x
    return np.round(x / quantum) * quantum


@njit(cache=True)
def dead_zone(x, band):
    """The continuous dead zone: 0 inside +-band, x shifted towards zero by band outside."""
    if x > band:
        return x - band
    if x < -band:
        return x + band
    return 0.0


@njit(cache=True)
def rate_limited(x, previous, max_step):
    """x moved from ``previous`` by at most ``max_step`` (> 0; 0: no limit)."""
    if max_step <= 0.0:
        return x
    return min(max(x, previous - max_step), previous + max_step)


@njit(cache=True)
def stribeck(v, coulomb, static_ratio, stribeck_velocity, smoothing, viscous):
    """Friction torque at velocity v: (Fc + (Fs - Fc) exp(-(v / vs)^2)) tanh(v / eps) + b v, Fs = ratio Fc."""
    if coulomb == 0.0 and viscous == 0.0:
        return 0.0
    r = v / stribeck_velocity
    # exp(-r^2) is exactly 0.0 beyond r^2 = 745.2 and tanh(s) exactly +-1.0 beyond |s| = 19.5 (float64): skipped
    bump = 0.0 if r * r > 746.0 else np.exp(-r * r)
    s = v / smoothing
    sign = 1.0 if s > 20.0 else (-1.0 if s < -20.0 else np.tanh(s))
    return coulomb * (1.0 + (static_ratio - 1.0) * bump) * sign + viscous * v


@njit(cache=True)
def torque_speed(tau, speed, u_max, no_load_speed):
    """The motor's torque-speed line: the torque available in the direction of motion falls linearly to zero at
    ``no_load_speed`` (braking is not limited beyond u_max); 0: no limit."""
    if no_load_speed <= 0.0:
        return tau
    top = u_max * (1.0 - speed / no_load_speed)  # the largest torque with +speed (voltage limit)
    bottom = -u_max * (1.0 + speed / no_load_speed)
    return min(max(tau, max(bottom, -u_max)), min(top, u_max))


@njit(cache=True)
def transmission(delta, relative_velocity, stiffness, damping, backlash):
    """Torque through a spring-damper with a total play ``backlash`` (a dead zone of half-width backlash / 2):
    zero while the gap is open."""
    half = 0.5 * backlash
    if delta > half:
        return stiffness * (delta - half) + damping * relative_velocity
    if delta < -half:
        return stiffness * (delta + half) + damping * relative_velocity
    return 0.0


@njit(cache=True)
def low_pass_factor(cutoff, dt):
    """The discrete first-order low-pass factor exp(-2 pi fc dt) (0 for fc = 0: no filter)."""
    if cutoff <= 0.0:
        return 0.0
    return np.exp(-2.0 * np.pi * cutoff * dt)


@njit(cache=True)
def period(dt, jitter, z, overrun, stretch):
    """The period the plant integrates over: dt + jitter z (z clipped to +-3), plus ``stretch`` periods on an
    overrun."""
    T = dt + jitter * min(max(z, -3.0), 3.0)
    if overrun:
        T += stretch * dt
    return T


@njit(cache=True)
def draw_value(u01, low, high, kind):
    """A drawn rig field from a U(0, 1) number: uniform (kind 0), log-uniform (1), uniform rounded (2)."""
    if kind == 1:
        return np.exp(np.log(low) + u01 * (np.log(high) - np.log(low)))
    v = low + u01 * (high - low)
    if kind == 2:
        return np.floor(v + 0.5)
    return v


@njit(cache=True)
def solve_small(A, b):
    """b := x with A x = b for a small dense A, in place (A is overwritten; Gaussian elimination with partial
    pivoting; no allocation, so the rig's RK4 stages can call it)."""
    n = b.shape[0]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if p != c:
            for k in range(n):
                A[c, k], A[p, k] = A[p, k], A[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for k in range(c, n):
                A[r, k] -= f * A[c, k]
            b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        s = b[c]
        for k in range(c + 1, n):
            s -= A[c, k] * b[k]
        b[c] = s / A[c, c]


def field_table() -> list[str]:
    """Markdown rows of every ``Realism`` field: name, default, unit, valid range and meaning (from the field's
    comment in this module, so the table cannot drift from the dataclass)."""
    import inspect
    import re

    comments: dict[str, str] = {}
    for line in inspect.getsource(Realism).splitlines():
        m = re.match(r"\s+(\w+): [^=]+= [^#]+#\s*(.*)", line)
        if m:
            comments[m.group(1)] = m.group(2)
    groups = {n: "actuator" for n in ACTUATOR} | {n: "plant" for n in PLANT_SIDE} | {"friction_smoothing": "plant"}
    groups |= {n: "sensing" for n in SENSING} | {n: "timing" for n in ("latency", "jitter", "overrun_probability")}
    groups["max_substep"] = "integration"
    rows = ["| field | kind | default | unit | valid | meaning |", "|---|---|---|---|---|---|"]
    for f in dataclasses.fields(Realism):
        scope = " (per joint)" if f.name in PER_JOINT else ""
        rows.append(
            f"| `{f.name}` | {groups[f.name]}{scope} | `{f.default!r}` | {UNITS[f.name]} | {RANGES[f.name]} "
            f"| {comments.get(f.name, '')} |"
        )
    return rows

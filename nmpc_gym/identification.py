"""Identification of a rig from data, as a lab does it: ``identify(env)`` returns the plant's params that fit it.

Only what a lab has is used: the observation (the measured state) and the command sent (the action). The
experiment is a soft PD loop (with the nominal model's gravity feed-forward) on a slow setpoint path plus an
excitation (a seeded random-phase multisine of 0.4-4 Hz, or a PRBS), ``duration`` seconds of ``env.step`` calls
over as many episodes of the same seed (the same rig) as it takes; no derivative is taken across a reset.

The fit uses the positions only (a rig's velocities are filtered differences): a 4th-order 6 Hz zero-phase
Butterworth of the positions, differentiated twice (central differences), an equation-error least squares
(``scipy.optimize.least_squares``, ``loss="soft_l1"``) of the plant's own inverse dynamics (the arm: the closed
form ``arm_mcg`` of ``nmpc_gym.plants.arm``; the pendulum: its equation) against the command passed through the
actuator model ``tau = k (u - dz sign(u))`` outside the band ``|u| <= dz`` (0 inside), delayed by the loop delay
(a grid search over whole and fractional samples) and filtered by the same Butterworth. The torque side of the fit
is filtered like the positions, so the filter's attenuation and phase cancel. Left out of the fit: the samples near
a timing glitch (an overrun: a period the plant ran longer, seen as a jump of the position change, ``_glitches``),
and per joint the samples slower than ``SLOW`` or within ``REVERSAL`` of a velocity reversal (stiction, the
Stribeck curve and the friction's sharp step, which the model's smooth Coulomb friction lacks).

The torque gain k is absorbed: the dynamics are linear in the masses, inertias, armature and friction, so those
divided by k are the equivalent model with unit gain (``IdentificationResult.params``, what
``agents.make(name, env, model_params=...)`` takes). On the arm the link inertials (m, I) are held at their nominal
values (with the gain they are not separately identifiable: only their ratio to k is) and the gain is fitted; on
the pendulum every parameter the torque scales (m, b) is fitted, so m is held at its nominal value in the fit (a
weighed pendulum) and the gain fitted: the reported m is nominal m / k.

The pendulum is identified upright, where the env starts it and its tasks run: the PD loop with the nominal gravity
feed-forward holds it (its unstable pole needs the loop anyway), and there the gravity torque m g l sin(theta),
known up to m, carries the mass; hanging would need a swing-up first and a reset option that changes the seed's
draws (the rig drawn after them). Its rig's Coulomb friction has no field in ``PendulumParams``: the fitted ``b``
absorbs it (the equivalent viscous friction at the experiment's speeds), so ``b`` is above the oracle's.

``method="regressor"`` (the arm) is a second, independent estimate: Pinocchio's joint-torque regressor
(``pinocchio.computeJointTorqueRegressor``, linear in the links' dynamic parameters) with the friction, armature and
dead-zone columns, solved by a plain linear least squares on the same data (the band of the dead zone and the delay
from the least-squares fit). ``oracle(env, seed)`` is the true equivalent model of the rig a seed draws (it reads
the env's draw: the test reference, never the identification).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from nmpc_gym import validation
from nmpc_gym.plants.arm import ARM, HANGING, A, ArmParams, arm_mcg
from nmpc_gym.plants.base import Plant, PlantParams
from nmpc_gym.plants.pendulum import PENDULUM, PendulumParams

EXCITATIONS = ("multisine", "prbs")
METHODS = ("lsq", "regressor")
MIN_DURATION = 8.0  # [s]: the shortest experiment that identifies (6.4 s fitted, 1.6 s held out; 5-6 s were
# measured to give a held-out fit worse than the nominal model on some rigs)
HOLDOUT = 0.2  # the last 20 % of the experiment is kept out of the fit (the held-out ``fit``)
CUTOFF = 6.0  # [Hz] the zero-phase Butterworth of the positions (4th order) ...
ORDER = 4
TRIM = (0.3, 0.2)  # [s] ... and the filter's edges cut from each segment's start and end
BAND = (0.4, 4.0)  # [Hz] the multisine's band
MULTISINE_PERIOD = 10.0  # [s]: its frequency grid is 1 / period
CREST_ITERATIONS = 40  # clipping iterations lowering the multisine's crest factor
PRBS_CLOCK = 0.1  # [s]: the PRBS holds each level this long (its band reaches about 0.44 / clock = 4.4 Hz)
MAX_DELAY = 6.0  # [samples] the largest loop delay the grid searches
DELAY_STEP = 0.1  # [samples] the fractional step of the grid
HORIZON = 0.5  # [s]: the held-out simulations' horizon
WINDOW_STEP = 0.25  # [s]: and the spacing of their starts
RAMP = 1.0  # [s]: the setpoint path ramps in over this time after each reset
GUARD = 0.15  # [s] a timing glitch (an overrun, seen in the positions) is cut out with this much either side
SLOW = 0.1  # [rad/s] (or the plant's velocity unit): samples of a slower joint are left out of its equation ...
REVERSAL = 0.05  # [s] ... and samples this close to a reversal of its velocity too
STRIBECK = (0.02, 0.5)  # [rad/s] the optional nuisance Stribeck velocity's range (above it, it trades with fc)
GAIN_RANGE = (0.5, 2.0)  # the torque gain's bounds in the fit [-]
DEAD_ZONE_MAX = 0.15  # the dead zone's bound in the fit [of u_max] (a wider band makes the command side vanish)
LOST = 1.5  # [rad]: a tracking error beyond this is a lost experiment (the pendulum fell over)


@dataclass(frozen=True)
class _Spec:
    """How one plant is identified."""

    plant: Plant
    default_fields: tuple[str, ...]
    linear: tuple[str, ...]  # the fields the torque scales (the dynamics are linear in them)
    gain_reference: str  # the field whose nominal value gives the gain when every linear field is fitted
    kp: tuple[float, ...]  # the soft PD loop [N m / rad], [N m s / rad]
    kd: tuple[float, ...]
    path: tuple[tuple[tuple[float, float, float], ...], ...]  # per output: (amplitude [rad], frequency [Hz], phase)
    amplitude: float  # the excitation's default peak [of u_max]
    inverse: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]  # (p, q, dq, ddq) -> torque
    feedforward: Callable[[np.ndarray, np.ndarray], np.ndarray]  # (nominal p, q) -> the gravity torque
    centre: tuple[float, ...]
    coulomb_nuisance: bool = False  # the params have no Coulomb friction: fit one as a nuisance (not in params)
    coulomb_eps: str | float = 0.05  # the smoothing of the nuisance friction's sign: a params field or a value


@njit(cache=True)
def _arm_inverse_kernel(Q, DQ, DDQ, p, out):
    """The arm's inverse dynamics per sample with the closed form ``arm_mcg`` (armature in M) plus its friction."""
    b1, b2, f1, f2, eps = p[A.b1], p[A.b2], p[A.fc1], p[A.fc2], p[A.coulomb_eps]
    for k in range(Q.shape[0]):
        M, C, G = arm_mcg(Q[k], DQ[k], p)
        v0, v1 = DQ[k, 0], DQ[k, 1]
        a0, a1 = DDQ[k, 0], DDQ[k, 1]
        out[k, 0] = M[0, 0] * a0 + M[0, 1] * a1 + C[0, 0] * v0 + C[0, 1] * v1 + G[0] + b1 * v0 + f1 * np.tanh(v0 / eps)
        out[k, 1] = M[1, 0] * a0 + M[1, 1] * a1 + C[1, 0] * v0 + C[1, 1] * v1 + G[1] + b2 * v1 + f2 * np.tanh(v1 / eps)


def _arm_inverse(p: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    out = np.empty_like(q)
    _arm_inverse_kernel(q, dq, ddq, p, out)
    return out


def _arm_gravity(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.asarray(arm_mcg(q, np.zeros(2), p)[2])


_PI = PendulumParams.index()


def _pendulum_inverse(p: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """m l^2 theta'' - m g l sin(theta) + b theta' (the pendulum's equation solved for the torque)."""
    m, l, b, g = p[_PI.m], p[_PI.l], p[_PI.b], p[_PI.g]
    return m * l * l * ddq - m * g * l * np.sin(q) + b * dq


def _pendulum_gravity(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.array([-p[_PI.m] * p[_PI.g] * p[_PI.l] * math.sin(q[0])])


SPECS: dict[str, _Spec] = {
    "arm": _Spec(
        plant=ARM,
        default_fields=("J1", "J2", "b1", "b2", "fc1", "fc2"),
        linear=("m1", "m2", "I1", "I2", "J1", "J2", "b1", "b2", "fc1", "fc2"),
        gain_reference="m1",
        kp=(40.0, 15.0),
        kd=(6.0, 2.0),
        path=(((0.5, 0.07, 0.0), (0.2, 0.17, 1.0)), ((0.4, 0.11, 0.5), (0.15, 0.23, 2.0))),
        amplitude=0.15,
        inverse=_arm_inverse,
        feedforward=_arm_gravity,
        centre=HANGING,
        coulomb_eps="coulomb_eps",
    ),
    "pendulum": _Spec(
        plant=PENDULUM,
        default_fields=("m", "b"),
        linear=("m", "b"),
        gain_reference="m",
        kp=(20.0,),
        kd=(5.0,),
        path=(((0.25, 0.09, 0.0), (0.1, 0.21, 1.0)),),
        amplitude=0.15,
        inverse=_pendulum_inverse,
        feedforward=_pendulum_gravity,
        centre=(0.0,),
    ),
}
PLANTS = {name: spec.plant for name, spec in SPECS.items()}


@dataclass(frozen=True)
class IdentificationResult:
    """An identified model of a rig.

    Attributes:
        params: the plant's params with the fitted fields replaced, the torque gain absorbed (the masses,
            inertias, armature and friction divided by it: the equivalent model with unit gain).
        fields: the fitted fields of ``params``.
        std: field -> standard error (from the Jacobian at the solution, the residual's correlation by the
            filter accounted for), in the units of ``params``.
        torque_gain: applied over commanded torque, k [-] (the pendulum: nominal m / fitted m).
        torque_gain_std: its standard error.
        dead_zone: the command's dead zone per input [input units, N m] ...
        dead_zone_fraction: ... and as a fraction of u_max.
        delay: the loop delay from the command to the applied torque [s] (the latency, the sensor delay and the
            actuator's lag as one delay).
        fit: the held-out normalised RMSE of the identified model: 0.5 s simulations from the measured state with
            the commands, against the measured positions (RMSE / std of the positions, averaged over the outputs).
        fit_nominal: the same for the nominal model (what identification improves on).
        duration, seed, excitation, method, actuator: the experiment and the fit.
        plant: the plant's name; env_id: the env's id (None if unknown).
    """

    params: PlantParams
    fields: tuple[str, ...]
    std: Mapping[str, float]
    torque_gain: float
    torque_gain_std: float
    dead_zone: tuple[float, ...]
    dead_zone_fraction: tuple[float, ...]
    delay: float
    fit: float
    fit_nominal: float
    duration: float
    seed: int
    excitation: str = "multisine"
    method: str = "lsq"
    actuator: bool = True
    plant: str = ""
    env_id: str | None = None
    extra: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        from nmpc_gym import __version__

        return {
            "plant": self.plant,
            "env_id": self.env_id,
            "params": dataclasses.asdict(self.params),
            "fields": list(self.fields),
            "std": dict(self.std),
            "torque_gain": self.torque_gain,
            "torque_gain_std": self.torque_gain_std,
            "dead_zone": list(self.dead_zone),
            "dead_zone_fraction": list(self.dead_zone_fraction),
            "delay": self.delay,
            "fit": _finite_or_none(self.fit),
            "fit_nominal": _finite_or_none(self.fit_nominal),
            "duration": self.duration,
            "seed": self.seed,
            "excitation": self.excitation,
            "method": self.method,
            "actuator": self.actuator,
            "extra": dict(self.extra),
            "nmpc_gym_version": __version__,
        }

    def to_json(self) -> str:
        """The record as JSON (strict: a fit that could not be computed is null)."""
        return json.dumps(self.to_dict(), indent=1, allow_nan=False)

    @classmethod
    def from_json(cls, text: str, plant: Plant | None = None) -> IdentificationResult:
        """The result of ``to_json`` (``plant``: the plant, else looked up by the recorded name)."""
        d = json.loads(text)
        name = d.get("plant", "")
        if plant is None:
            if name not in PLANTS:
                raise ValueError(f"unknown plant {name!r} in the identification record; valid: {list(PLANTS)}")
            plant = PLANTS[name]
        elif name and plant.name != name:
            raise ValueError(f"the identification record is of the {name!r} plant, not {plant.name!r}")
        params = plant.params_type(**d["params"])
        return cls(
            params=params,
            fields=tuple(d["fields"]),
            std={k: float(v) for k, v in d["std"].items()},
            torque_gain=float(d["torque_gain"]),
            torque_gain_std=float(d["torque_gain_std"]),
            dead_zone=tuple(float(v) for v in d["dead_zone"]),
            dead_zone_fraction=tuple(float(v) for v in d["dead_zone_fraction"]),
            delay=float(d["delay"]),
            fit=math.nan if d["fit"] is None else float(d["fit"]),
            fit_nominal=math.nan if d["fit_nominal"] is None else float(d["fit_nominal"]),
            duration=float(d["duration"]),
            seed=int(d["seed"]),
            excitation=d.get("excitation", "multisine"),
            method=d.get("method", "lsq"),
            actuator=bool(d.get("actuator", True)),
            plant=plant.name,
            env_id=d.get("env_id"),
            extra={k: float(v) for k, v in d.get("extra", {}).items()},
        )


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def load(path: str | Path, plant: Plant | None = None) -> IdentificationResult:
    """An identification record written by ``to_json`` (``scripts/identify.py --out``)."""
    return IdentificationResult.from_json(Path(path).read_text(), plant)


@dataclass(frozen=True)
class Oracle:
    """The true equivalent model of a rig (from the env's draw): the reference of the accuracy tables and tests."""

    params: PlantParams
    torque_gain: float
    dead_zone: tuple[float, ...]
    dead_zone_fraction: tuple[float, ...]
    delay: float
    realism: Mapping[str, Any]


# -- the experiment -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Episode:
    y: np.ndarray  # (N + 1, ny) measured positions
    u: np.ndarray  # (N, nu) commands
    start: int  # global sample index of y[0]


def _spec(env: Any) -> tuple[_Spec, Any]:
    task = getattr(getattr(env, "unwrapped", env), "task", None)
    if task is None:
        raise ValueError(f"env must be a nmpc_gym env (with env.unwrapped.task), got {env!r}")
    name = task.plant.name
    if name not in SPECS:
        raise ValueError(
            f"identification is not supported for the {name!r} plant (no actuator and joint model to fit); "
            f"supported plants: {list(SPECS)}"
        )
    return SPECS[name], task


def _excitation(kind: str, n: int, dt: float, amplitude: np.ndarray, seed: int) -> np.ndarray:
    """(n, nu) excitation samples: a random-phase multisine on the band (the inputs on interleaved frequencies,
    so they are uncorrelated) or a PRBS, peak ``amplitude``; seeded."""
    nu = amplitude.shape[0]
    rng = np.random.default_rng([seed, 7419])
    t = np.arange(n) * dt
    out = np.empty((n, nu))
    if kind == "multisine":
        ks = np.arange(math.ceil(BAND[0] * MULTISINE_PERIOD), math.floor(BAND[1] * MULTISINE_PERIOD) + 1)
        n_period = int(round(MULTISINE_PERIOD / dt))
        for j in range(nu):
            lines = ks[j::nu]
            phases = _low_crest_phases(lines, n_period, np.asarray(rng.uniform(0.0, 2.0 * np.pi, lines.shape[0])))
            one = np.cos(2 * np.pi * np.outer(np.arange(n_period), lines) / n_period + phases).sum(axis=1)
            freqs = lines / MULTISINE_PERIOD
            signal = np.cos(2 * np.pi * np.outer(t, freqs) + phases).sum(axis=1)
            out[:, j] = amplitude[j] * signal / np.abs(one).max()
    else:
        hold = max(1, int(round(PRBS_CLOCK / dt)))
        levels = rng.integers(0, 2, size=(n // hold + 1, nu)) * 2.0 - 1.0
        out[:] = amplitude * np.repeat(levels, hold, axis=0)[:n]
    return out


def _low_crest_phases(lines: np.ndarray, n: int, phases: np.ndarray, iterations: int = CREST_ITERATIONS) -> np.ndarray:
    """Phases of a flat multisine on the FFT ``lines`` of an ``n``-sample period with a low crest factor (more power
    for the same peak): from the random ``phases``, clip the period at 80 % of its peak and keep the clipped
    signal's phases at the lines, repeated (the clipping algorithm of Van der Ouderaa et al., 1988)."""
    spectrum = np.zeros(n // 2 + 1, dtype=complex)
    for _ in range(iterations):
        spectrum[:] = 0.0
        spectrum[lines] = np.exp(1j * phases)
        x = np.fft.irfft(spectrum, n)
        peak = np.abs(x).max()
        phases = np.angle(np.fft.rfft(np.clip(x, -0.8 * peak, 0.8 * peak))[lines])
    return phases


def _smoothstep(t: float) -> float:
    s = min(max(t / RAMP, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _run(env: Any, spec: _Spec, task: Any, seed: int, duration: float, exc: np.ndarray) -> list[_Episode]:
    """The experiment: episodes of ``seed`` until ``duration`` seconds of steps; raises if it diverges."""
    dt, u_max = task.dt, np.asarray(task.u_max, float)
    out = np.asarray(task.plant.output_index)
    vel = np.asarray(task.plant.velocity_index)
    nominal = task.params.to_array()
    kp, kd, centre = np.array(spec.kp), np.array(spec.kd), np.array(spec.centre)
    n_total = exc.shape[0]
    episodes: list[_Episode] = []
    k = 0
    while k < n_total:
        obs, _ = env.reset(seed=seed)
        start = k
        ys, us = [], []
        while k < n_total:
            x = obs[task.state_slice]
            q, dq = x[out], x[vel]
            t = k * dt
            ramp = _smoothstep((k - start) * dt)
            r = centre + ramp * np.array(
                [sum(a * math.sin(2 * math.pi * f * t + ph) for a, f, ph in p) for p in spec.path]
            )
            if np.any(np.abs(q - r) > LOST):
                raise ValueError(
                    f"the identification experiment lost the setpoint at t = {t:.2f} s (episode {len(episodes)}): "
                    f"positions {q.tolist()} vs setpoint {r.tolist()} (more than {LOST} rad apart); lower the "
                    f"amplitude (got {np.abs(exc).max(axis=0).tolist()} N m peak) or use another excitation"
                )
            u = spec.feedforward(nominal, q) + kp * (r - q) - kd * dq + exc[k]
            u = np.clip(u, -u_max, u_max)
            ys.append(q.copy())
            us.append(u)
            obs, _, terminated, truncated, _ = env.step(u)
            k += 1
            if terminated:
                raise ValueError(
                    f"the identification experiment diverged at t = {k * dt:.2f} s (episode {len(episodes)}): the "
                    f"state {obs[task.state_slice].tolist()} left its limits and the env terminated; lower the "
                    f"amplitude (got {np.abs(exc).max(axis=0).tolist()} N m peak) or use another excitation"
                )
            if truncated:
                break
        ys.append(obs[task.state_slice][out].copy())
        episodes.append(_Episode(np.array(ys), np.array(us), start))
    return episodes


# -- the data -------------------------------------------------------------------------------------------------
@dataclass
class _Piece:
    """A stretch of one episode without a reset: its filtered positions and derivatives (edges trimmed)."""

    episode: int
    a: int  # y rows [a, b) of the episode, filtered together
    b: int
    keep: slice  # the kept rows of [a, b) (the filter's edges trimmed)
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    y: np.ndarray  # the measured positions of the kept rows
    glitch: np.ndarray  # the kept rows near a timing glitch (``_glitches``)


def _butter(dt: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy.signal import butter

    b, a = butter(ORDER, CUTOFF, fs=1.0 / dt)
    return np.asarray(b), np.asarray(a)


def _glitches(y: np.ndarray, quantum: np.ndarray, guard: int) -> np.ndarray:
    """The rows of positions ``y`` near a timing glitch (a period the plant ran longer than dt, an overrun): a step
    whose position change is off the local median change (of 7 steps) by more than 60 % of it plus 2.5 quanta on
    some output, with ``guard`` rows either side."""
    from scipy.ndimage import median_filter

    d = np.diff(y, axis=0)
    med = median_filter(d, size=(7, 1), mode="nearest")
    bad = np.any(np.abs(d - med) > 0.6 * np.abs(med) + 2.5 * quantum + 1e-12, axis=1)
    flags = np.zeros(y.shape[0], dtype=bool)
    flags[1:] |= bad
    if guard and flags.any():
        flags = np.convolve(flags.astype(float), np.ones(2 * guard + 1), mode="same") > 0
    return flags


def _pieces(
    episodes: list[_Episode], dt: float, split: int, filt: tuple[np.ndarray, np.ndarray], quantum: np.ndarray
) -> tuple[list[_Piece], list[_Piece]]:
    """(fit pieces, held-out pieces): each episode cut at the global sample ``split``, each part filtered alone."""
    from scipy.signal import filtfilt

    lo, hi = int(round(TRIM[0] / dt)), int(round(TRIM[1] / dt))
    fit: list[_Piece] = []
    held: list[_Piece] = []
    for e, ep in enumerate(episodes):
        n = ep.y.shape[0]
        cut = min(max(split - ep.start, 0), n)
        for a, b, dest in ((0, cut, fit), (cut, n, held)):
            if b - a < lo + hi + 20:
                continue
            qf = filtfilt(filt[0], filt[1], ep.y[a:b], axis=0)
            dq = np.gradient(qf, dt, axis=0)
            ddq = np.gradient(dq, dt, axis=0)
            keep = slice(lo, b - a - hi)
            glitch = _glitches(ep.y[a:b], quantum, int(round(GUARD / dt)))[keep]
            dest.append(_Piece(e, a, b, keep, qf[keep], dq[keep], ddq[keep], ep.y[a:b][keep], glitch))
    return fit, held


def _dead_zone(u: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """tau / k: 0 inside the band |u| <= dz, u - dz sign(u) outside."""
    return np.where(np.abs(u) > dz, u - dz * np.sign(u), 0.0)


def _shift(u: np.ndarray, delay: float, n: int) -> np.ndarray:
    """(n, nu): the sequence u (zero before its start, held after its end) delayed by ``delay`` samples, linearly
    interpolated between samples."""
    d = int(math.floor(delay))
    f = delay - d
    idx = np.arange(n) - d
    pad = np.vstack((np.zeros((1, u.shape[1])), u))  # row 0: the zero torque before the episode's first command

    def at(i: np.ndarray) -> np.ndarray:
        return pad[np.clip(i, -1, u.shape[0] - 1) + 1]

    return (1.0 - f) * at(idx) + f * at(idx - 1)


def _near_reversal(pieces: list[_Piece], guard: float, dt: float) -> np.ndarray:
    """(rows, inputs): within ``guard`` seconds of a sign change of the joint's (filtered) velocity, where the
    friction's sharp step, smeared by the filter in the torque but not in the model's friction of the filtered
    velocity, makes the equation wrong (it would bias the inertias: the acceleration peaks there)."""
    out = []
    g = int(round(guard / dt))
    for pc in pieces:
        rows, nu = pc.dq.shape
        flip = np.zeros((rows, nu), dtype=bool)
        flip[1:] = np.sign(pc.dq[1:]) != np.sign(pc.dq[:-1])
        if g:
            kernel = np.ones(2 * g + 1)
            flip = np.stack([np.convolve(flip[:, j].astype(float), kernel, mode="same") > 0 for j in range(nu)], axis=1)
        out.append(flip)
    return np.vstack(out)


@dataclass
class _Problem:
    """The equation-error problem: k filt(DZ(u delayed)) = inverse dynamics of the true-unit params.

    The parameter vector is [the fitted fields in true units..., k, dz per input] (k and dz only with the actuator
    model). The torque scales every field of ``spec.linear``; the fields it holds at their nominal values fix the
    scale (else the equation k tau = f(p) has the trivial solution k, p -> 0): when every linear field is fitted,
    ``spec.gain_reference`` is held at its nominal value and is reported as nominal / k.
    """

    spec: _Spec
    task: Any
    episodes: list[_Episode]
    pieces: list[_Piece]
    filt: tuple[np.ndarray, np.ndarray]
    fields: tuple[str, ...]
    actuator: bool
    stribeck: bool = False  # fit the nuisance friction (``friction``)

    def __post_init__(self) -> None:
        self.q = np.vstack([p.q for p in self.pieces])
        self.dq = np.vstack([p.dq for p in self.pieces])
        self.ddq = np.vstack([p.ddq for p in self.pieces])
        u = np.vstack([ep.u for ep in self.episodes])
        self.scale = np.maximum(u.std(axis=0), 1e-6)
        self.nominal: PlantParams = self.task.params
        self.names = list(self.nominal.field_names())
        self.index = {n: i for i, n in enumerate(self.names)}
        self.p_nominal = self.nominal.to_array()
        self.nu = self.task.nu
        linear = self.spec.linear
        self.held_reference = self.actuator and all(f in self.fields for f in linear)
        self.reference = self.spec.gain_reference if self.spec.gain_reference in self.fields else None
        self.free = tuple(f for f in self.fields if not (self.held_reference and f == self.reference))
        self.linear_idx = [self.index[n] for n in linear]
        self.glitch = np.concatenate([p.glitch for p in self.pieces])
        # the (row, input) pairs in the fit: not near a timing glitch, and the joint not slower than ``SLOW`` (where
        # stiction and the Stribeck curve, which the model's smooth Coulomb friction lacks, dominate)
        self.mask = (
            ~self.glitch[:, None] & (np.abs(self.dq) > SLOW) & ~_near_reversal(self.pieces, REVERSAL, self.task.dt)
        )
        self.f_scale = 1.0

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """(true-unit params array, k, dz, nuisance friction (nu, 3): Coulomb, Stribeck excess, Stribeck velocity)."""
        p = self.p_nominal.copy()
        for j, n in enumerate(self.free):
            p[self.index[n]] = theta[j]
        i = len(self.free)
        nz = np.zeros((self.nu, 3))
        nz[:, 2] = 1.0
        per = self.per()
        if per:
            nz[:, 3 - per :] = np.asarray(theta[i : i + per * self.nu]).reshape(self.nu, per)
        i += per * self.nu
        if self.actuator:
            return p, float(theta[i]), np.asarray(theta[i + 1 :]), nz
        return p, 1.0, np.zeros(self.nu), nz

    def per(self) -> int:
        """The nuisance parameters per joint (0 without ``stribeck``)."""
        return (3 if self.spec.coulomb_nuisance else 2) if self.stribeck else 0

    def nuisance_names(self) -> list[str]:
        if not self.stribeck:
            return []
        kinds = (["coulomb"] if self.spec.coulomb_nuisance else []) + ["stribeck", "stribeck_velocity"]
        return [f"{kind}{j + 1}" for j in range(self.nu) for kind in kinds]

    def equivalent(self, theta: np.ndarray) -> np.ndarray:
        """[the fields' values in the unit-gain model..., k, dz..., the nuisance friction (amplitudes over k)...]."""
        p, k, dz, nz = self.unpack(theta)
        p = p.copy()
        p[self.linear_idx] /= k
        per = self.per()
        nz = nz[:, 3 - per :].copy() if per else np.zeros((self.nu, 0))
        nz[:, :-1] /= k
        return np.concatenate(([p[self.index[f]] for f in self.fields], [k], dz, nz.ravel()))

    def eps(self) -> float:
        e = self.spec.coulomb_eps
        return float(getattr(self.nominal, e)) if isinstance(e, str) else float(e)

    def friction(self, nz: np.ndarray) -> np.ndarray:
        """The nuisance friction: c tanh(v / eps) + s tanh(v / eps) exp(-(v / vs)^2) per joint (what the model's
        friction lacks: a Coulomb term if it has none, the Stribeck curve's excess at low speed)."""
        t = np.tanh(self.dq / self.eps())
        return t * (nz[:, 0] + nz[:, 1] * np.exp(-((self.dq / nz[:, 2]) ** 2)))

    def params_of(self, eq: np.ndarray) -> PlantParams:
        values = dict(zip(self.names, self.p_nominal.tolist(), strict=True))
        k = float(eq[len(self.fields)])
        for n in self.spec.linear:  # the held linear fields in the unit-gain model
            values[n] /= k
        for j, f in enumerate(self.fields):
            values[f] = float(eq[j])
        cls = type(self.nominal)
        for name in cls.POSITIVE:  # a model must stay valid (the bounds keep these positive; this is a guard)
            values[name] = max(values[name], 1e-9)
        for name in cls.NONNEG:
            values[name] = max(values[name], 0.0)
        return cls(**values)

    def torque(self, dz: np.ndarray, delay: float) -> np.ndarray:
        """The filtered torque over k at the kept rows of the pieces (the command's dead zone, then the delay)."""
        from scipy.signal import filtfilt

        out = []
        cache: dict[int, np.ndarray] = {}
        for pc in self.pieces:
            if pc.episode not in cache:
                ep = self.episodes[pc.episode]
                cache[pc.episode] = _shift(_dead_zone(ep.u, dz), delay, ep.y.shape[0])
            tau = cache[pc.episode][pc.a : pc.b]
            out.append(filtfilt(self.filt[0], self.filt[1], tau, axis=0)[pc.keep])
        return np.vstack(out)

    def residual(self, theta: np.ndarray, delay: float) -> np.ndarray:
        p, k, dz, nz = self.unpack(theta)
        model = self.spec.inverse(p, self.q, self.dq, self.ddq)
        if self.stribeck:
            model = model + self.friction(nz)
        return ((k * self.torque(dz, delay) - model) / self.scale)[self.mask].ravel()

    def robust_scale(self, theta: np.ndarray, delay: float) -> None:
        """Set the robust loss's scale to the residual's robust standard deviation (1.4826 MAD) at ``theta``."""
        r = self.residual(theta, delay)
        self.f_scale = max(float(1.4826 * np.median(np.abs(r - np.median(r)))), 1e-6)

    def start(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x0, lower, upper) of the parameter vector."""
        x0, lo, hi = [], [], []
        cls = type(self.nominal)
        for n in self.free:
            v = self.p_nominal[self.index[n]]
            if n in cls.POSITIVE:
                x0.append(v)
                lo.append(1e-3 * max(abs(v), 1e-3))
                hi.append(np.inf)
            elif n in cls.NONNEG:
                x0.append(max(v, 0.01))
                lo.append(0.0)
                hi.append(np.inf)
            else:
                x0.append(v)
                lo.append(-np.inf)
                hi.append(np.inf)
        u_max = np.asarray(self.task.u_max, float)
        for j in range(self.nu if self.stribeck else 0):
            if self.spec.coulomb_nuisance:
                x0.append(0.0)
                lo.append(0.0)
                hi.append(0.2 * u_max[j])
            x0.extend([0.0, 0.2])
            lo.extend([0.0, STRIBECK[0]])
            hi.extend([0.2 * u_max[j], STRIBECK[1]])
        if self.actuator:
            x0.append(1.0)
            lo.append(GAIN_RANGE[0])
            hi.append(GAIN_RANGE[1])
            x0.extend(0.01 * u_max)
            lo.extend([0.0] * self.nu)
            hi.extend(DEAD_ZONE_MAX * u_max)
        return np.array(x0), np.array(lo), np.array(hi)


def _solve(prob: _Problem, delay: float, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, loss: str) -> Any:
    from scipy.optimize import least_squares

    return least_squares(
        prob.residual, np.clip(x0, lo, hi), bounds=(lo, hi), args=(delay,), loss=loss, f_scale=prob.f_scale,
        x_scale="jac", method="trf", max_nfev=200,
    )  # fmt: skip


def _fit_lsq(prob: _Problem) -> tuple[np.ndarray, np.ndarray, float]:
    """(the equivalent vector, its covariance, the delay [samples, the hold's half sample included]): a grid
    over the delay (whole samples, then tenths around the best) of plain least squares, then soft_l1 at the best."""
    x0, lo, hi = prob.start()
    nominal = min(prob.task.sensing.delay(prob.task.dt) / prob.task.dt + 0.5, MAX_DELAY + 0.5)  # the lab's nominal
    first = _solve(prob, nominal, x0, lo, hi, "linear")
    prob.robust_scale(first.x, nominal)
    x0 = first.x
    best: tuple[float, float, np.ndarray] | None = None
    for d in np.arange(0.5, MAX_DELAY + 0.5 + 1e-9, 1.0):
        sol = _solve(prob, float(d), x0 if best is None else best[2], lo, hi, "linear")
        if best is None or sol.cost < best[0]:
            best = (float(sol.cost), float(d), sol.x)
    assert best is not None
    centre = best[1]
    for d in np.round(np.arange(centre - 0.9, centre + 0.9 + 1e-9, DELAY_STEP), 6):
        if d < 0.5 - 1e-9 or d > MAX_DELAY + 0.5 + 1e-9 or abs(d - centre) < 1e-9:
            continue
        sol = _solve(prob, float(d), best[2], lo, hi, "linear")
        if sol.cost < best[0]:
            best = (float(sol.cost), float(d), sol.x)
    prob.robust_scale(best[2], best[1])  # again at the best delay, from the clean fit's residual
    sol = _solve(prob, best[1], best[2], lo, hi, "soft_l1")
    names = [*prob.free, *(["stribeck"] * (prob.per() * prob.nu)), *(["torque_gain"] if prob.actuator else [])]
    names += [f"dead_zone{j + 1}" for j in range(prob.nu if prob.actuator else 0)]
    stuck = [
        f"{name} = {x:.4g}"
        for name, x, a, b in zip(names, sol.x, lo, hi, strict=True)
        if name != "stribeck" and ((a > 0 and x <= a * (1 + 1e-6)) or x >= b * (1 - 1e-6))
    ]
    if stuck:
        raise ValueError(
            f"the fit of {list(prob.fields)} is not identifiable from this experiment: {stuck} reached the bound of "
            "its range; fit fewer fields (the default ones), or a longer or larger experiment"
        )
    jac = np.asarray(sol.jac)
    m, n = jac.shape
    sigma2 = 2.0 * float(sol.cost) / max(m - n, 1)
    correlation = (0.5 / prob.task.dt) / CUTOFF  # the filtered residual: about this many samples per independent one
    cov = np.linalg.pinv(jac.T @ jac) * sigma2 * correlation
    x = np.asarray(sol.x, float)
    eq = prob.equivalent(x)
    G = np.empty((eq.shape[0], n))  # the delta method: d equivalent / d theta
    for j in range(n):
        h = 1e-6 * max(abs(x[j]), 1e-3)
        xp = x.copy()
        xp[j] += h
        G[:, j] = (prob.equivalent(xp) - eq) / h
    return eq, G @ cov @ G.T, best[1]


def _regressor_fit(prob: _Problem, eq_lsq: np.ndarray, delay: float) -> tuple[np.ndarray, np.ndarray]:
    """The arm by Pinocchio's joint-torque regressor: a linear least squares of the filtered command outside the
    dead zone's band (the band and the delay of the least-squares fit) in the unit-gain unknowns s = 1 / k (on the
    links' torque Y pi, their dynamic parameters pi nominal), J', b', fc' and dz per joint; returns the equivalent
    vector [fields..., k, dz...] and its covariance."""
    import pinocchio as pin
    from scipy.signal import filtfilt

    from nmpc_gym.plants.arm_pinocchio import PinocchioArm

    links = ArmParams(**{**dataclasses.asdict(prob.nominal), "J1": 0.0, "J2": 0.0})
    arm = PinocchioArm(links, prob.task.dt, 1)
    model, data = arm.model, arm.data
    pi = np.concatenate([model.inertias[i].toDynamicParameters() for i in (1, 2)])
    n = prob.q.shape[0]
    base = np.empty((n, 2))
    for k in range(n):
        Y = pin.computeJointTorqueRegressor(model, data, prob.q[k], prob.dq[k], prob.ddq[k])
        base[k] = Y @ pi
    nf, nu = len(prob.fields), prob.nu
    band = eq_lsq[nf + 1 : nf + 1 + nu]
    stribeck = prob.stribeck
    stribeck_velocity = eq_lsq[nf + 1 + nu :].reshape(nu, 2)[:, 1] if stribeck else np.ones(nu)  # the lsq fit's
    eps = float(prob.p_nominal[A.coulomb_eps])
    lhs_parts, sign_parts = [], []
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for pc in prob.pieces:
        if pc.episode not in cache:
            ep = prob.episodes[pc.episode]
            outside = np.abs(ep.u) > band
            nrow = ep.y.shape[0]
            cache[pc.episode] = (
                _shift(np.where(outside, ep.u, 0.0), delay, nrow),
                _shift(np.where(outside, np.sign(ep.u), 0.0), delay, nrow),
            )
        lhs, sgn = cache[pc.episode]
        lhs_parts.append(filtfilt(prob.filt[0], prob.filt[1], lhs[pc.a : pc.b], axis=0)[pc.keep])
        sign_parts.append(filtfilt(prob.filt[0], prob.filt[1], sgn[pc.a : pc.b], axis=0)[pc.keep])
    lhs_all, sign_all = np.vstack(lhs_parts), np.vstack(sign_parts)
    # unknowns: s, then per joint j: J_j, b_j, fc_j, dz_j, the Stribeck excess:
    # filt(u 1_out) = s Y pi + J ddq + b dq + fc tanh + dz filt(sign 1_out) + st tanh exp(-(dq / vs)^2)
    X = np.zeros((2 * n, 11 if stribeck else 9))
    rhs = np.zeros(2 * n)
    for j in range(2):
        rows = slice(j * n, (j + 1) * n)
        X[rows, 0] = base[:, j]
        X[rows, 1 + 4 * j] = prob.ddq[:, j]
        X[rows, 2 + 4 * j] = prob.dq[:, j]
        X[rows, 3 + 4 * j] = np.tanh(prob.dq[:, j] / eps)
        X[rows, 4 + 4 * j] = sign_all[:, j]
        if stribeck:
            X[rows, 9 + j] = np.tanh(prob.dq[:, j] / eps) * np.exp(-((prob.dq[:, j] / stribeck_velocity[j]) ** 2))
        rhs[rows] = lhs_all[:, j]
        X[rows] /= prob.scale[j]
        rhs[rows] /= prob.scale[j]
    rows_in = prob.mask.T.ravel()  # the lsq fit's rows: no timing glitch, the joint not slow
    X, rhs = X[rows_in], rhs[rows_in]
    sol, *_ = np.linalg.lstsq(X, rhs, rcond=None)
    res = rhs - X @ sol
    sigma2 = float(res @ res) / max(X.shape[0] - X.shape[1], 1) * (0.5 / prob.task.dt) / CUTOFF
    cov = np.linalg.pinv(X.T @ X) * sigma2
    where = {"J1": 1, "b1": 2, "fc1": 3, "J2": 5, "b2": 6, "fc2": 7}
    idx = [where[f] for f in prob.fields]
    s = float(sol[0])
    nuisance = [sol[9], stribeck_velocity[0], sol[10], stribeck_velocity[1]] if stribeck else []
    eq = np.concatenate((sol[idx], [1.0 / s], sol[[4, 8]], nuisance))
    G = np.zeros((eq.shape[0], X.shape[1]))  # d eq / d sol
    for r, c in enumerate(idx):
        G[r, c] = 1.0
    G[nf, 0] = -1.0 / (s * s)
    G[nf + 1, 4] = G[nf + 2, 8] = 1.0
    if stribeck:
        G[nf + 3, 9] = G[nf + 5, 10] = 1.0
    return eq, G @ cov @ G.T


def _simulate_fit(
    task: Any, params: PlantParams, pieces: list[_Piece], episodes: list[_Episode], dz: np.ndarray, delay: float
) -> float:
    """The held-out normalised RMSE of simulations of ``params`` (``HORIZON`` long, or the piece's length if
    shorter) from the filtered measured state with the commands (dead zone, delay), against the measured positions:
    RMSE / std of the positions, averaged over the outputs. Windows across a timing glitch are left out (all are
    used if every window has one)."""
    model = task.make_model(params)
    dt = task.dt
    step = max(1, int(round(WINDOW_STEP / dt)))
    out, vel = np.asarray(task.plant.output_index), np.asarray(task.plant.velocity_index)
    ys = [pc.y for pc in pieces if pc.q.shape[0] > 1]
    if not ys:
        return float("nan")
    for skip_glitches in (True, False):
        errs = []
        for pc in pieces:
            n = pc.q.shape[0]
            h = min(max(1, int(round(HORIZON / dt))), n - 1)
            if h < 1:
                continue
            ep = episodes[pc.episode]
            u_app = _shift(_dead_zone(ep.u, dz), delay - 0.5, ep.y.shape[0])  # the torque held over [k, k + 1)
            first = pc.a + pc.keep.start
            for i in range(0, n - h, step):
                if skip_glitches and pc.glitch[i : i + h + 1].any():  # the data's time axis is off there
                    continue
                x = np.zeros(task.nx)
                x[out], x[vel] = pc.q[i], pc.dq[i]
                pred = np.empty((h, out.shape[0]))
                for j in range(h):
                    x = model.step(x, u_app[first + i + j])
                    if not np.all(np.isfinite(x)):
                        x = np.full(task.nx, 1e3)
                    pred[j] = x[out]
                errs.append(pred - pc.y[i + 1 : i + 1 + h])
        if errs:
            e = np.vstack(errs)
            std = np.maximum(np.vstack(ys).std(axis=0), 1e-9)
            return float(np.mean(np.sqrt(np.mean(e * e, axis=0)) / std))
    return float("nan")


# -- the API --------------------------------------------------------------------------------------------------
def _check_fields(spec: _Spec, task: Any, fields: Sequence[str] | None) -> tuple[str, ...]:
    valid = task.params.field_names()
    if fields is None:
        return spec.default_fields
    if isinstance(fields, str):
        fields = (fields,)
    fields = tuple(fields)
    bad = [f for f in fields if f not in valid]
    if bad:
        raise ValueError(f"unknown fields {bad} of {type(task.params).__name__}; valid: {list(valid)}")
    limits = [f for f in fields if f in task.plant.limit_fields]
    if limits:
        raise ValueError(f"fields {limits} are input limits (known, not identified); valid: {list(valid)}")
    if not fields or len(set(fields)) != len(fields):
        raise ValueError(f"fields must name distinct fields of {type(task.params).__name__}, got {list(fields)}")
    return fields


def _amplitude(spec: _Spec, task: Any, amplitude: float | Sequence[float] | None) -> np.ndarray:
    """The excitation's peak per input: ``amplitude`` checked against u_max, or the plant's default share of it."""
    u_max = np.asarray(task.u_max, float)
    if amplitude is None:
        return spec.amplitude * u_max
    amp = validation.vector("amplitude", amplitude, task.nu, positive=True)
    if np.any(amp > u_max):
        raise ValueError(f"amplitude must be in (0, u_max = {u_max.tolist()}], got {amplitude!r}")
    return amp


def _check_regressor(spec: _Spec, fields: tuple[str, ...], actuator: bool) -> None:
    """Method "regressor" is the arm's, with its default fields and the actuator model; otherwise a ValueError."""
    if spec.plant is not ARM:
        raise ValueError(f"method 'regressor' (Pinocchio's torque regressor) is for the arm, not {spec.plant.name!r}")
    if set(fields) != set(SPECS["arm"].default_fields) or not actuator:
        raise ValueError(
            f"method 'regressor' fits the arm's {list(SPECS['arm'].default_fields)} with the gain and the dead "
            f"zone; got fields {list(fields)}, actuator={actuator}"
        )


def _position_quantum(task: Any) -> np.ndarray:
    """The encoder resolution per measured position the task declares (its datasheet; 0: exact)."""
    n_pos = len(task.plant.output_index)
    quantum = np.zeros(n_pos)
    declared = task.sensing.position_quantum
    quantum[: len(declared)] = declared[:n_pos]
    return quantum


def identify(
    env: Any,
    fields: Sequence[str] | None = None,
    seed: int = 0,
    duration: float = 30.0,
    excitation: str = "multisine",
    amplitude: float | Sequence[float] | None = None,
    method: str = "lsq",
    actuator: bool = True,
    stribeck: bool = False,
) -> IdentificationResult:
    """Identify the plant behind ``env`` (one rig: the one ``env.reset(seed=seed)`` draws) from an experiment.

    Args:
        env: a nmpc_gym env of the arm or the pendulum (an ideal id, a rig id or ``realism=``).
        fields: the params fields to fit (default: the arm's J1 J2 b1 b2 fc1 fc2; the pendulum's m b), with the
            torque gain and the dead zone.
        seed: the episodes' seed (the rig) and the excitation's.
        duration: seconds of experiment (>= ``MIN_DURATION``; the last 20 % is held out).
        excitation: "multisine" or "prbs".
        amplitude: the excitation's peak [input units], a number or one per input (default 0.15 u_max).
        method: "lsq" (the equation-error fit) or "regressor" (the arm: Pinocchio's torque regressor, linear).
        actuator: False fits no dead zone and no gain (the negative control: biased).
        stribeck: also fit a nuisance Stribeck excess per joint (s tanh(v / eps) exp(-(v / vs)^2), vs in
            ``STRIBECK``; reported in ``extra``, not in ``params``, which has no such term). Off by default: with a
            plain Coulomb friction it trades with fc.

    Raises:
        ValueError: for a plant that cannot be identified, a bad argument (named with the valid choices) or an
            experiment that diverges.
    """
    spec, task = _spec(env)
    fields = _check_fields(spec, task, fields)
    seed = validation.integer("seed", seed, minimum=0)
    duration = validation.real("duration", duration)
    if duration < MIN_DURATION:
        raise ValueError(f"duration must be at least {MIN_DURATION} s to identify the plant, got {duration!r}")
    excitation = validation.choice("excitation", excitation, EXCITATIONS)
    method = validation.choice("method", method, METHODS)
    actuator = validation.boolean("actuator", actuator)
    stribeck = validation.boolean("stribeck", stribeck)
    u_max = np.asarray(task.u_max, float)
    amp = _amplitude(spec, task, amplitude)
    if method == "regressor":
        _check_regressor(spec, fields, actuator)
    dt = task.dt
    if CUTOFF >= 0.45 / dt:
        raise ValueError(f"identification filters at {CUTOFF} Hz: it needs dt < {0.45 / CUTOFF:.3g} s, got dt = {dt}")
    n = int(round(duration / dt))
    exc = _excitation(excitation, n, dt, amp, seed)
    episodes = _run(env, spec, task, seed, duration, exc)
    filt = _butter(dt)
    fit_pieces, held = _pieces(episodes, dt, int(round((1.0 - HOLDOUT) * n)), filt, _position_quantum(task))
    prob = _Problem(spec, task, episodes, fit_pieces, filt, fields, actuator, stribeck)
    eq, cov, delay = _fit_lsq(prob)
    if method == "regressor":
        eq, cov = _regressor_fit(prob, eq, delay)
    nf = len(fields)
    if not np.all(np.isfinite(eq)):
        raise ValueError(f"the identification failed: the fit is not finite ({eq.tolist()}); try a longer duration")
    params = prob.params_of(eq)
    std_all = np.sqrt(np.maximum(np.diag(cov), 0.0))
    std = {f: float(std_all[j]) for j, f in enumerate(fields)}
    gain, gain_std = float(eq[nf]), (float(std_all[nf]) if actuator else 0.0)
    dz = np.asarray(eq[nf + 1 : nf + 1 + task.nu], float)
    extra = dict(zip(prob.nuisance_names(), (float(v) for v in eq[nf + 1 + task.nu :]), strict=True))
    fit = _simulate_fit(task, params, held, episodes, dz, delay)
    fit_nominal = _simulate_fit(task, task.params, held, episodes, np.zeros(task.nu), delay)
    env_spec = getattr(env, "spec", None)
    return IdentificationResult(
        params=params,
        fields=fields,
        std=std,
        torque_gain=float(gain),
        torque_gain_std=float(gain_std),
        dead_zone=tuple(float(v) for v in dz),
        dead_zone_fraction=tuple(float(v) for v in dz / u_max),
        delay=float((delay - 0.5) * dt),
        fit=fit,
        fit_nominal=fit_nominal,
        duration=float(duration),
        seed=seed,
        excitation=excitation,
        method=method,
        actuator=actuator,
        plant=spec.plant.name,
        env_id=getattr(env_spec, "id", None),
        extra=extra,
    )


def oracle(env: Any, seed: int = 0) -> Oracle:
    """The true equivalent model of the rig ``env.reset(seed=seed)`` draws (it reads the draw: the reference of
    tests and accuracy tables, not an identification): the armature added to J, the rig's viscous and Coulomb
    friction to b and fc, the masses, inertias, armature and friction divided by the torque gain; the dead zone
    in input units; the delay = latency (rig and env) + sensor delay + actuator lag."""
    spec, task = _spec(env)
    _, info = env.reset(seed=validation.integer("seed", seed, minimum=0))
    true = type(task.params)(**info["params"])
    rig = dict(info.get("realism") or {})
    nu = task.nu
    k = float(rig.get("torque_gain", 1.0))

    def joint(name: str) -> tuple[float, ...]:
        v = rig.get(name, 0.0)
        return tuple(float(x) for x in v) if isinstance(v, (tuple, list)) else (float(v),) * nu

    armature, viscous, coulomb = joint("armature"), joint("viscous"), joint("coulomb")
    values = dataclasses.asdict(true)
    if spec.plant is ARM:
        for j in range(2):
            values[f"J{j + 1}"] += armature[j]
            values[f"b{j + 1}"] += viscous[j]
            values[f"fc{j + 1}"] += coulomb[j]
    else:
        values["b"] += viscous[0]
    for name in spec.linear:
        values[name] /= k
    u_max = np.asarray(task.u_max, float)
    dzf = float(rig.get("dead_zone", 0.0))
    unwrapped = getattr(env, "unwrapped", env)
    delay = (
        float(rig.get("latency", 0.0))
        + float(getattr(unwrapped, "latency", 0.0))
        + int(rig.get("sensor_delay", 0)) * task.dt
        + float(rig.get("actuator_lag", 0.0))
    )
    return Oracle(
        params=type(task.params)(**values),
        torque_gain=k,
        dead_zone=tuple(float(dzf * m) for m in u_max),
        dead_zone_fraction=(dzf,) * nu,
        delay=delay,
        realism=rig,
    )


def errors(result: IdentificationResult, truth: Oracle) -> dict[str, float]:
    """Relative errors of an identification against the oracle: each fitted field, the gain, and the dead zone
    (as an error in units of u_max: fraction identified minus true)."""
    out = {}
    for f in result.fields:  # relative; absolute where the true value is 0 (e.g. no armature)
        true, got = getattr(truth.params, f), getattr(result.params, f)
        out[f] = got / true - 1.0 if true != 0 else got
    out["torque_gain"] = result.torque_gain / truth.torque_gain - 1.0
    for j, v in enumerate(result.dead_zone_fraction):
        out[f"dead_zone{j + 1}"] = v - truth.dead_zone_fraction[j]
    return out

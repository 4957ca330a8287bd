"""The observer of a model-based agent: a state estimator and delay compensation on the agent's own prediction model
(``EstimatorTuning``, composed into each config as ``observer``; ``agents.make`` attaches an ``Observer``).

A controller is model + estimator + control law. The model-based agents re-simulate their predictions from the state
they are given; on a rig whose velocities are differenced quantised encoder positions and whose loop has a latency,
the observed state is noisy and late, and the agents chatter or lose the reference. The estimators (``ESTIMATORS``):

* ``"none"``: state feedback, the observed state as it is.
* ``"kalman"``: an extended Kalman filter on the agent's discretised model (the same RK4 steps as its predictions)
  that measures only the position states (the plant's states that are not velocities, ``Plant.velocity_index``;
  x1 for Van der Pol) and ignores the observed velocities. Its prediction step uses the input the agent sent last
  period (with ``delay_compensation`` the one that the delay made apply over that period). Measurement noise:
  ``position_noise`` [position units^2] per position. Process noise: a white input disturbance of standard deviation
  ``process_noise`` x u_max per input and period through the model's input Jacobian of the step (so mostly on the
  velocities, as a wrong load or friction would). Jacobians by forward differences of the compiled RK4 step, the
  whole filter step one compiled kernel (``ekf_step``).
* ``"offset_free"``: the same filter with its state augmented by a constant input disturbance d (a random walk of
  ``disturbance_noise`` x u_max per period; initial standard deviation ``INITIAL_DISTURBANCE_STD`` x u_max): the
  offset-free estimator of the MPC literature. The agent's predictions then use the filter's d in place of its own
  one-step disturbance estimate (``agents.disturbance``: one source for one concept; ``FilterDisturbance``), and
  the delay compensation includes it. For the agents whose predictions include a disturbance (nmpc, snmpc,
  gnmpc, nlmpc, rti).
* ``"auto"`` (the default): chosen from what the task declares it observes (``task.sensing``, a ``Sensing``):
  exact sensing -> ``"none"`` with no delay compensation (the ideal envs act exactly as without an observer, bit
  for bit); measured sensing -> the plant's choice for the agent (``Plant.estimators``, picked by measurement on the
  plant's rig family; ``"kalman"`` where the plant names none).

``delay_compensation=T`` [s]: before the control law, the state (estimated or observed) is predicted T seconds ahead
with the model and the inputs already sent that apply in that window (the agent remembers its own last inputs):
x(t + T) from the inputs sent at t - T .. t - dt. T is the known loop delay; a fraction of a period is integrated
as a shorter RK4 segment (the env applies a latency exactly, at the switching instant). Default (None): the declared
delay, ``task.sensing.delay(dt)`` (latency plus sensor delay); 0 switches it off. ``position_noise`` defaults
(None) to the declared quantisation's variance, quantum^2 / 12 (``Sensing.position_variances``), or to a
4096-count encoder's where the sensing declares exact positions. A non-finite estimate resets the filter to the
observed state (``last_info["estimator_reset"]``). The initial covariance is ``position_noise`` on the positions
and ``INITIAL_VELOCITY_VARIANCE`` on the velocities, the initial estimate the first observed state.

A Luenberger observer with a fixed gain was not kept: the EKF costs about the same (one compiled kernel of a few
dozen RK4 steps per sample) and its gain is chosen by the noise levels and follows the linearisation.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from nmpc_gym import validation
from nmpc_gym.dynamics import Model, PlantDefinition
from nmpc_gym.dynamics.integrators import rk4_inplace, specialise
from nmpc_gym.task import TrackingTask

KERNELS = (
    "propagate",
    "_sandwich",
    "_add_weighted",
    "_jacobians",
    "_update",
    "ekf_step",
    "ekf_offset_free_step",
)  # templates compiled per plant (``kernels_for``)

ESTIMATORS = ("auto", "none", "kalman", "offset_free")
ENCODER_COUNTS = 4096
POSITION_NOISE = (2.0 * math.pi / ENCODER_COUNTS) ** 2 / 12.0  # variance of a 4096-count quantisation [rad^2]
# the input-disturbance standard deviation per period, as a fraction of u_max: of 0.0025 / 0.005 / 0.01 / 0.02,
# measured on both rig families, 0.005 gave the lower input variation at about the same error (docs/rig_ready.md
# compares 0.01 against it)
PROCESS_NOISE = 0.005
INITIAL_VELOCITY_VARIANCE = 1.0  # the filter's initial velocity variance [velocity units^2]
DISTURBANCE_NOISE = 0.002  # the offset-free filter's random walk of d per period, as a fraction of u_max
INITIAL_DISTURBANCE_STD = 0.1  # the offset-free filter's initial standard deviation of d, as a fraction of u_max
FD_EPS = 1e-6  # relative forward-difference step of the Jacobians


@dataclass(frozen=True)
class EstimatorTuning:
    """The state estimator and delay compensation of a model-based agent (see ``agents.observer``).

    Attributes:
        estimator: "auto" (from ``task.sensing``: see the module docstring), "none" (the observed state),
            "kalman" (an EKF measuring the positions) or "offset_free" (the EKF with an input-disturbance state).
        delay_compensation: the known loop delay [s] the state is predicted over before the control law (0: off;
            None: the task's declared delay, ``task.sensing.delay(dt)``).
        position_noise: the EKF's measurement noise variance per position [position units^2] (> 0; None: from the
            declared quantisation).
        process_noise: the EKF's process noise, an input-disturbance standard deviation per period as a
            fraction of each input's limit (> 0).
        disturbance_noise: the offset-free filter's random walk of d, a standard deviation per period as a fraction
            of each input's limit (> 0).
    """

    estimator: str = "auto"
    delay_compensation: float | None = None
    position_noise: float | None = None
    process_noise: float = PROCESS_NOISE
    disturbance_noise: float = DISTURBANCE_NOISE

    def __post_init__(self) -> None:
        validation.choice("estimator", self.estimator, ESTIMATORS)
        if self.delay_compensation is not None:
            validation.real("delay_compensation", self.delay_compensation, nonneg=True)
        if self.position_noise is not None:
            validation.real("position_noise", self.position_noise, positive=True)
        validation.real("process_noise", self.process_noise, positive=True)
        validation.real("disturbance_noise", self.disturbance_noise, positive=True)

    def resolve(self, task: TrackingTask, agent: str = "") -> EstimatorTuning:
        """This tuning with every automatic value decided for ``agent`` on ``task`` (``task.sensing``): a concrete
        estimator, the delay compensation [s] and the position noise (a resolved tuning comes back unchanged)."""
        sensing = task.sensing
        estimator = self.estimator
        if estimator == "auto":
            estimator = "none" if sensing.exact else task.plant.estimators.get(agent, "kalman")
        delay = self.delay_compensation
        if delay is None:
            delay = 0.0 if sensing.exact else sensing.delay(task.dt)
        noise = self.position_noise
        if noise is None:
            vel = set(task.plant.velocity_index)
            declared = sensing.position_variances([i for i in range(task.nx) if i not in vel])
            noise = float(np.max(declared)) if declared.size and np.max(declared) > 0 else POSITION_NOISE
        return dataclasses.replace(self, estimator=estimator, delay_compensation=delay, position_noise=noise)

    @property
    def active(self) -> bool:
        """Whether a resolved tuning needs an ``Observer`` (otherwise the agent acts on the observed state)."""
        if self.estimator == "auto" or self.delay_compensation is None:
            raise ValueError("resolve() the tuning for a task first")
        return self.estimator != "none" or self.delay_compensation > 0


# -- templates (plain Python; compiled per plant by ``specialise``) ----------------------------------
def propagate(x0, U, hs, ns, p, d):
    """The state after the segments s = 0.. of ``ns[s]`` RK4 steps of size ``hs[s]`` with ``U[s] + d`` held."""
    n = x0.shape[0]
    x = x0.copy()
    k1, k2, k3, k4, tmp = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    u = np.empty(U.shape[1])
    for s in range(U.shape[0]):
        for b in range(U.shape[1]):
            u[b] = U[s, b] + d[b]
        rk4_inplace(x, u, p, hs[s], ns[s], k1, k2, k3, k4, tmp)
    return x


def _sandwich(A, P):
    """A P A' (small dense matrices, loops: no BLAS call on transposed views)."""
    n = A.shape[0]
    AP = np.zeros((n, n))
    for a in range(n):
        for c in range(n):
            acc = 0.0
            for e in range(n):
                acc += A[a, e] * P[e, c]
            AP[a, c] = acc
    out = np.empty((n, n))
    for a in range(n):
        for c in range(n):
            acc = 0.0
            for e in range(n):
                acc += AP[a, e] * A[c, e]
            out[a, c] = acc
    return out


def _jacobians(x, U, hs, ns, p, d, w_var, eps):
    """(F(x, d), Phi = dF/dx, Gamma = dF/dd) of the segments (``propagate``) by forward differences."""
    nx, nu = x.shape[0], U.shape[1]
    xm = propagate(x, U, hs, ns, p, d)
    Phi = np.empty((nx, nx))
    Gam = np.empty((nx, nu))
    xp = np.empty(nx)
    for i in range(nx):
        step = eps * max(1.0, abs(x[i]))
        xp[:] = x
        xp[i] += step
        fp = propagate(xp, U, hs, ns, p, d)
        for a in range(nx):
            Phi[a, i] = (fp[a] - xm[a]) / step
    dp = d.copy()
    for b in range(nu):
        step = eps * max(1.0, math.sqrt(w_var[b]))
        dp[b] = d[b] + step
        fp = propagate(x, U, hs, ns, p, dp)
        dp[b] = d[b]
        for a in range(nx):
            Gam[a, b] = (fp[a] - xm[a]) / step
    return xm, Phi, Gam


def _add_weighted(M, G, w):
    """M[:n, :n] += G diag(w) G' in place, n = G's rows (a process or measurement noise through its gain)."""
    n, m = G.shape
    for a in range(n):
        for c in range(n):
            acc = 0.0
            for b in range(m):
                acc += G[a, b] * w[b] * G[c, b]
            M[a, c] += acc


def _update(xm, Pm, meas, y, R):
    """The measurement update of the positions ``y = x[meas]``: K = P- H' (H P- H' + diag(R))^-1, Joseph form.
    Returns (x+, P+, K)."""
    n, nm = xm.shape[0], meas.shape[0]
    S = np.empty((nm, nm))
    PHt = np.empty((n, nm))
    for a in range(n):
        for j in range(nm):
            PHt[a, j] = Pm[a, meas[j]]
    for i in range(nm):
        for j in range(nm):
            S[i, j] = Pm[meas[i], meas[j]] + (R[i] if i == j else 0.0)
    K = np.ascontiguousarray(np.linalg.solve(S, np.ascontiguousarray(PHt.T)).T)  # (n, nm); S symmetric
    xn = xm.copy()
    for j in range(nm):
        e = y[j] - xm[meas[j]]
        for a in range(n):
            xn[a] += K[a, j] * e
    IKH = np.eye(n)
    for a in range(n):
        for j in range(nm):
            IKH[a, meas[j]] -= K[a, j]
    Pn = _sandwich(IKH, Pm)
    _add_weighted(Pn, K, R)
    for a in range(n):  # symmetrise (rounding)
        for c in range(a + 1, n):
            v = 0.5 * (Pn[a, c] + Pn[c, a])
            Pn[a, c] = v
            Pn[c, a] = v
    return xn, Pn, K


def ekf_step(x, P, U, hs, ns, p, meas, y, R, w_var, eps):
    """One EKF step: predict over the segments (``propagate``), update with the positions ``y = x[meas]``.

    Phi = dF/dx and Gamma = dF/dd (d an input disturbance on every segment) by forward differences;
    P- = Phi P Phi' + Gamma diag(w_var) Gamma'; then ``_update``. Returns (x+, P+, K); non-finite values
    propagate (the caller checks).
    """
    nu = U.shape[1]
    xm, Phi, Gam = _jacobians(x, U, hs, ns, p, np.zeros(nu), w_var, eps)
    Pm = _sandwich(Phi, P)
    _add_weighted(Pm, Gam, w_var)
    return _update(xm, Pm, meas, y, R)


def ekf_offset_free_step(z, P, U, hs, ns, p, meas, y, R, w_var, q_var, eps):
    """One step of the offset-free EKF on z = [x; d], d a constant input disturbance (a random walk of variance
    ``q_var`` per period) that every segment adds to the inputs: Phi_z = [[Phi, Gamma], [0, I]], the process noise
    Gamma diag(w_var) Gamma' on x and diag(q_var) on d; the same update (``_update``). Returns (z+, P+, K)."""
    nu = U.shape[1]
    nx = z.shape[0] - nu
    xm, Phi, Gam = _jacobians(z[:nx], U, hs, ns, p, z[nx:], w_var, eps)
    A = np.zeros((nx + nu, nx + nu))
    for a in range(nx):
        for c in range(nx):
            A[a, c] = Phi[a, c]
        for b in range(nu):
            A[a, nx + b] = Gam[a, b]
    for b in range(nu):
        A[nx + b, nx + b] = 1.0
    Pm = _sandwich(A, P)
    _add_weighted(Pm, Gam, w_var)  # on the x block
    for b in range(nu):
        Pm[nx + b, nx + b] += q_var[b]
    zm = np.empty(nx + nu)
    zm[:nx] = xm
    zm[nx:] = z[nx:]
    return _update(zm, Pm, meas, y, R)


def kernels_for(plant: PlantDefinition) -> Any:
    """This module's kernels (``KERNELS``) compiled for ``plant``."""
    return specialise(plant.deriv, __name__)


def _segment(dt: float, fraction: float, substeps: int) -> tuple[float, int]:
    """(RK4 step size, number of steps) of a segment of ``fraction`` periods, at least the model's resolution."""
    n = max(1, math.ceil(fraction * substeps - 1e-9))
    return fraction * dt / n, n


class FilterDisturbance:
    """The offset-free filter's d in the place of an agent's one-step disturbance estimate
    (``agents.disturbance.DisturbanceEstimate``'s interface: ``d``, ``gain``, ``update``, ``predict``, ``reset``,
    ``forget``), so that the agent's predictions use the filter's estimate: one source of d."""

    gain = 1.0  # the agent's correction makes (and keeps) the one-step prediction F(x, u + d)

    def __init__(self, model: Model, observer: Observer) -> None:
        self.model, self.observer = model, observer
        self.x_pred: np.ndarray | None = None

    @property
    def d(self) -> np.ndarray:
        return self.observer.d

    def reset(self) -> None:
        self.x_pred = None

    def forget(self) -> None:
        self.x_pred = None

    def update(self, x: np.ndarray) -> np.ndarray:
        """The filter's d (the filter updated it from this sample's measurement already)."""
        return self.observer.d

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self.x_pred = self.model.step(x, u + self.observer.d)
        return self.x_pred


class Observer:
    """The estimator and delay compensation of one agent (``EstimatorTuning``), on the agent's model.

    Per sample: ``estimate(x_observed, info) -> x`` (the state the control law uses), then ``record(u)`` with the
    input sent. ``reset()`` at an episode start.
    """

    def __init__(self, model: Model, task: TrackingTask, tuning: EstimatorTuning) -> None:
        tuning = tuning.resolve(task)
        self.model, self.tuning = model, tuning
        self.offset_free = tuning.estimator == "offset_free"
        self.kalman = tuning.estimator in ("kalman", "offset_free")
        self.q_var = (tuning.disturbance_noise * task.u_max) ** 2
        self._d_limit = task.u_max
        vel = set(task.plant.velocity_index)
        self.meas = np.array([i for i in range(task.nx) if i not in vel], dtype=np.int64)
        self.R = np.full(self.meas.shape[0], tuning.position_noise)
        self.w_var = (tuning.process_noise * task.u_max) ** 2
        dt, nsub = model.dt, model.substeps
        ratio = tuning.delay_compensation / dt
        m = math.floor(ratio + 1e-9)
        f = ratio - m
        if f < 1e-9:
            f = 0.0
        self.delay_periods, self.delay_fraction = m, f
        # the inputs sent, newest first: hist[j] = u(t - (j + 1) dt); the EKF needs up to u(t - (m + 2) dt)
        self._hist_len = m + 2
        # the EKF's period [t - dt, t): u(t - (m + 2) dt) for f dt, then u(t - (m + 1) dt) for (1 - f) dt
        if f > 0:
            (h0, n0), (h1, n1) = _segment(dt, f, nsub), _segment(dt, 1.0 - f, nsub)
            self._ekf_idx = np.array([m + 1, m], dtype=np.int64)
            self._ekf_h, self._ekf_n = np.array([h0, h1]), np.array([n0, n1], dtype=np.int64)
        else:
            self._ekf_idx = np.array([m], dtype=np.int64)
            self._ekf_h, self._ekf_n = np.array([model.rk4_step]), np.array([nsub], dtype=np.int64)
        # the window [t, t + T): u(t - (m + 1) dt) for f dt, then u(t - m dt) .. u(t - dt) for dt each
        idx, hs, ns = [], [], []
        if f > 0:
            h0, n0 = _segment(dt, f, nsub)
            idx, hs, ns = [m], [h0], [n0]
        for j in range(m - 1, -1, -1):
            idx.append(j)
            hs.append(model.rk4_step)
            ns.append(nsub)
        self._ahead_idx = np.array(idx, dtype=np.int64)
        self._ahead_h, self._ahead_n = np.array(hs, dtype=np.float64), np.array(ns, dtype=np.int64)
        self._zero = np.zeros(task.nu)
        nz = task.nx + (task.nu if self.offset_free else 0)  # the filter's state: x, or [x; d]
        self._P0 = np.zeros((nz, nz))
        for i in range(task.nx):
            self._P0[i, i] = tuning.position_noise if i in set(self.meas.tolist()) else INITIAL_VELOCITY_VARIANCE
        for b in range(nz - task.nx):
            self._P0[task.nx + b, task.nx + b] = (INITIAL_DISTURBANCE_STD * task.u_max[b]) ** 2
        self.reset()
        self.warm_up()

    def reset(self) -> None:
        """Start an episode: no estimate yet, no input sent (the env's held input starts at zero), d = 0."""
        self.x: np.ndarray | None = None
        self.d = self._zero.copy()  # the offset-free filter's input disturbance (0 for the other estimators)
        self.P = self._P0.copy()
        self.K: np.ndarray | None = None  # the last Kalman gain (n, n_positions)
        self.hist = np.zeros((self._hist_len, self._zero.shape[0]))

    def record(self, u: np.ndarray) -> None:
        """The input sent this sample (it applies from t + delay_compensation)."""
        self.hist[1:] = self.hist[:-1]
        self.hist[0] = u

    def _restart(self, x_obs: np.ndarray) -> np.ndarray:
        self.x, self.P, self.d = x_obs.copy(), self._P0.copy(), self._zero.copy()
        return self.x

    def filtered(self, x_obs: np.ndarray) -> tuple[np.ndarray, bool]:
        """The EKF estimate of the current state from the observed state's positions; (x, reset)."""
        if self.x is None:
            return self._restart(x_obs), False
        model = self.model
        kernels = kernels_for(model.plant)
        U = self.hist[self._ekf_idx]
        try:
            if self.offset_free:
                zn, Pn, K = kernels.ekf_offset_free_step(
                    np.concatenate([self.x, self.d]), self.P, U, self._ekf_h, self._ekf_n, model.p_array,
                    self.meas, x_obs[self.meas], self.R, self.w_var, self.q_var, FD_EPS,
                )  # fmt: skip
            else:
                zn, Pn, K = kernels.ekf_step(
                    self.x, self.P, U, self._ekf_h, self._ekf_n, model.p_array, self.meas, x_obs[self.meas], self.R,
                    self.w_var, FD_EPS,
                )  # fmt: skip
        except np.linalg.LinAlgError:  # a non-finite or singular innovation covariance
            zn = Pn = np.full(1, np.nan)
            K = None
        if not (np.isfinite(zn).all() and np.isfinite(Pn).all()):
            return self._restart(x_obs), True
        nx = x_obs.shape[0]
        self.x, self.P, self.K = zn[:nx], Pn, K
        if self.offset_free:
            self.d = np.clip(zn[nx:], -self._d_limit, self._d_limit)
        return self.x, False

    def ahead(self, x: np.ndarray) -> np.ndarray:
        """``x`` predicted over ``delay_compensation`` with the inputs sent that apply in that window (plus the
        offset-free filter's d)."""
        if self._ahead_idx.shape[0] == 0:
            return x
        model = self.model
        return kernels_for(model.plant).propagate(
            x, self.hist[self._ahead_idx], self._ahead_h, self._ahead_n, model.p_array, self.d
        )

    def estimate(self, x_obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The state the control law uses: filtered (``estimator``), then predicted over the delay. Never NaN:
        a non-finite result falls back to the observed state (``info["estimator_reset"]`` is True)."""
        x, reset = self.filtered(x_obs) if self.kalman else (x_obs, False)
        x = self.ahead(x)
        if not np.isfinite(x).all():
            x, reset = x_obs.copy(), True
            if self.kalman:
                self._restart(x_obs)
        info["estimator_reset"] = reset
        return x

    def warm_up(self) -> None:
        """Compile (or load) the kernels now, so that no ``act`` compiles; leaves the observer reset."""
        x = self.model.plant.rest_state(np.zeros(self.model.ny))
        self.estimate(x, {})
        self.record(self._zero)
        self.estimate(x, {})
        kernels_for(self.model.plant).propagate(
            x,
            np.zeros((1, self._zero.shape[0])),
            np.array([self.model.rk4_step]),
            np.array([1]),
            self.model.p_array,
            self._zero,
        )
        self.reset()

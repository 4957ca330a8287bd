"""nMPC's offset-free input-disturbance estimate, shared by every model-based agent that offers it (through
``agents.correction.ModelCorrection``).

Because nMPC, gnmpc and the full NMPC re-simulate from the measured state, a wrong model parameter shows
up as a predicted drift that a constant output bias cannot cancel. The one-step prediction error of the
full state is therefore integrated into an input disturbance d (least squares through
``Gamma = d[y; y'](t+1)/du``), which the predictions include: at steady state the prediction error, and with
it the offset, vanishes.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nmpc_gym import validation
from nmpc_gym.dynamics import Model
from nmpc_gym.task import TrackingTask


def disturbance_gain(value: float) -> float:
    """Validate an integration gain of the estimate, in [0, 1] (0 switches it off)."""
    gain = validation.real("disturbance_gain", value, nonneg=True)
    if gain > 1:
        raise ValueError(f"disturbance_gain must be in [0, 1], got {value!r}")
    return gain


@njit(cache=True)
def _update_disturbance(d, B, ex, out, vel, dt, gain, d_max):
    """d + gain * pinv(Gamma) e, ``Gamma = [dt^2/2 B; dt B] = d[y; dy](t+1)/du``, clipped to +-d_max.

    pinv(Gamma) e = B^-1 (c1 e_y + c2 e_dy) / (c1^2 + c2^2) since B is square and invertible.
    """
    c1, c2 = 0.5 * dt * dt, dt
    v = np.empty(out.shape[0])
    for i in range(out.shape[0]):
        v[i] = (c1 * ex[out[i]] + c2 * ex[vel[i]]) / (c1 * c1 + c2 * c2)
    d_new = d + gain * np.linalg.solve(B, v)
    return np.minimum(np.maximum(d_new, -d_max), d_max)


class DisturbanceEstimate:
    """The estimate d and the one-step prediction x_hat(t+1|t) it is updated from.

    Per sample: ``update(x)`` (uses the prediction made at the previous sample), the controller uses ``d``
    in its predictions, then ``predict(x, u)`` stores x_hat(t+1|t) = F(x, u + d).
    """

    def __init__(self, model: Model, task: TrackingTask, gain: float) -> None:
        self.model, self.gain = model, disturbance_gain(gain)
        self._out = task.output_index
        self._vel = np.array(task.plant.velocity_index, dtype=np.int64)
        self._limit = task.u_max
        self.reset()

    def reset(self) -> None:
        self.d = np.zeros(self._limit.shape[0])
        self.x_pred: np.ndarray | None = None

    def forget(self) -> None:
        """Drop the prediction (after a fallback input it is not the input applied)."""
        self.x_pred = None

    def update(self, x: np.ndarray) -> np.ndarray:
        """Integrate the one-step prediction error at the measured state x; returns d."""
        if self.gain > 0 and self.x_pred is not None:
            self.d = _update_disturbance(
                self.d,
                self.model.input_gain(x),
                x - self.x_pred,
                self._out,
                self._vel,
                self.model.dt,
                self.gain,
                self._limit,
            )
        return self.d

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x_hat(t+1|t) = F(x, u + d), stored for the next update; returned."""
        self.x_pred = self.model.step(x, u + self.d)
        return self.x_pred

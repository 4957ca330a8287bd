"""The model correction of the model-based agents and its lifecycle: one component instead of one copy per agent.

Every sample the agent compares the measurement with what its model predicted at the previous sample and
corrects the next predictions with the difference, in up to two ways:

* the output bias phi = y_m(t) - y_hat(t|t-1) of Eq. 5, added over the horizon (``output_bias``: nMPC,
  SnMPC, PIDnMPC's adaptive mode, gnmpc);
* nMPC's input-disturbance estimate d (``agents.disturbance.DisturbanceEstimate``, on when its gain > 0),
  which the model rollouts include (nMPC, SnMPC, gnmpc, the full NMPCs).

Lifecycle: ``reset()`` at an episode start; per sample ``update(x) -> (d, phi)``, the control law, then
``predict(x, u, y_next)`` with the input u it returns; ``forget()`` after a fallback (the input applied is
not the one the predictions were made with).
"""

from __future__ import annotations

import numpy as np

from agents.disturbance import DisturbanceEstimate
from nmpc_gym.dynamics import Model
from nmpc_gym.task import TrackingTask


class ModelCorrection:
    """The output bias phi and the input-disturbance estimate d of one agent (see the module docstring).

    Args:
        model: the agent's prediction model (the disturbance estimate steps it).
        task: the task (output and velocity indices, input limits).
        gain: the disturbance estimate's integration gain in [0, 1] (0: no estimate, d stays 0).
        output_bias: keep y_hat(t+1|t) and return phi from ``update`` (False: phi is None).
    """

    def __init__(self, model: Model, task: TrackingTask, gain: float, *, output_bias: bool = True) -> None:
        self.estimate = DisturbanceEstimate(model, task, gain)
        self.output_bias = output_bias
        self._out = task.output_index
        self.reset()

    @property
    def gain(self) -> float:
        return self.estimate.gain

    @property
    def d(self) -> np.ndarray:
        """The current input-disturbance estimate."""
        return self.estimate.d

    def reset(self) -> None:
        """Start an episode: no prediction, d = 0."""
        self.y_pred: np.ndarray | None = None  # y_hat(t|t-1) without the bias
        self.estimate.reset()

    def forget(self) -> None:
        """Drop the predictions (after a fallback input they are not those of the input applied); d is kept."""
        self.y_pred = None
        self.estimate.forget()

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(d, phi) at the measured state x: d integrated from the previous one-step prediction error, phi =
        y_m - y_hat(t|t-1) (zeros at the first sample; None without ``output_bias``)."""
        d = self.estimate.update(x)
        if not self.output_bias:
            return d, None
        y_m = x[self._out]
        return d, (y_m - self.y_pred if self.y_pred is not None else np.zeros_like(y_m))

    def predict(self, x: np.ndarray, u: np.ndarray, y_next: np.ndarray | None = None) -> None:
        """Store the predictions the next ``update`` compares with, after the input u was chosen at state x.

        ``y_next`` is the control law's own y_hat(t+1|t) (the DMC laws: free response plus the move's
        effect); without it the output bias uses the model's one-step prediction F(x, u + d). The state
        prediction F(x, u + d) is made when the disturbance estimate is on or the output bias needs it.
        """
        if y_next is None and self.output_bias:
            y_next = self.estimate.predict(x, u)[self._out]
        elif self.estimate.gain > 0:
            self.estimate.predict(x, u)
        if self.output_bias:
            self.y_pred = y_next
